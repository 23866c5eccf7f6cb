//! Shared pieces of the benchmarks (the bench targets live in `benches/benches/`, the per-path
//! tick probe in `src/bin/tick-probe.rs`).
//!
//! Nothing here is unit-tested: the benches are the check. `cargo bench -p foresight-benches`
//! runs them all and ends with the `summary` bench's table.

pub mod callgrind;
pub mod clock;
pub mod fixture;
pub mod paths;
pub mod peak;
pub mod probe;
pub mod report;
pub mod workload;
