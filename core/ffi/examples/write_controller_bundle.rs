//! Writes the benchmarks' controller-scale bundle (random weights at controller scale: latent 64,
//! policy LSTM 256, dynamics hidden 256, classifier bi-LSTM 128, bank 4096, N = 200, l = 10; see
//! `benches/src/fixture.rs`) to a file, for timing the C++ example controller:
//!
//! ```text
//! cargo run --release -p foresight-ffi --example write_controller_bundle -- controller.fsgt
//! ```

fn main() {
    let Some(path) = std::env::args_os().nth(1) else {
        eprintln!("usage: write_controller_bundle OUT.fsgt");
        std::process::exit(2);
    };
    let bytes = foresight_benches::fixture::controller_bundle();
    if let Err(e) = std::fs::write(&path, &bytes) {
        eprintln!("error: cannot write {}: {e}", path.to_string_lossy());
        std::process::exit(1);
    }
    println!(
        "{}: {} bytes ({})",
        path.to_string_lossy(),
        bytes.len(),
        foresight_benches::fixture::describe()
    );
}
