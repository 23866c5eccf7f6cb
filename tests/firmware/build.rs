// A freestanding static x86-64 Linux executable: no C runtime, no libc (the bins bring their own
// `_start`, `exit_group` and mem functions). Link args go to the bins only, not build scripts.
fn main() {
    for arg in ["-nostartfiles", "-nostdlib", "-static", "-no-pie"] {
        println!("cargo:rustc-link-arg-bins={arg}");
    }
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=tiny.fsgt");
}
