//! Artifact 2, no panic: the same program, but the panic handler calls a function that is
//! defined nowhere. Built in the `fw` profile (fat LTO, one codegen unit, panic = abort), the
//! link fails with "undefined symbol: foresight_core_panic_path_survived" if any panic path of
//! `Bundle::load`, `Monitor::new`, `step`, `begin`, `advance` or `reset` survives optimisation.
#![no_std]
#![no_main]

#[path = "../app.rs"]
mod app;
#[path = "../rt.rs"]
mod rt;

unsafe extern "Rust" {
    /// Never defined: referencing it is the proof obligation.
    fn foresight_core_panic_path_survived() -> !;
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    // SAFETY: never called if the link succeeds (there is no definition to call).
    unsafe { foresight_core_panic_path_survived() }
}
