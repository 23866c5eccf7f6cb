//! Generates the C header from `src/lib.rs` and the modules it declares with cbindgen into `$OUT_DIR/foresight.h`. The
//! checked-in copy is `include/foresight.h`; `tests/header.rs` fails when the two differ.

use std::path::PathBuf;

fn main() {
    let dir = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    println!("cargo:rerun-if-changed=src");
    println!("cargo:rerun-if-changed=cbindgen.toml");
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("cbindgen.toml parses");
    // `with_src` parses this file and the module files it declares (no `cargo metadata` run from
    // the build script).
    cbindgen::Builder::new()
        .with_config(config)
        .with_src(dir.join("src/lib.rs"))
        .generate()
        .expect("cbindgen generates the header")
        .write_to_file(out.join("foresight.h"));
}
