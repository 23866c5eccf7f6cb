//! `include/foresight.h` is the header cbindgen generates from `src/` (`build.rs` writes it
//! to `$OUT_DIR`). After changing the ABI: `FORESIGHT_BLESS=1 cargo test -p foresight-ffi --test
//! header` rewrites the checked-in copy.

#[test]
fn checked_in_header_is_current() {
    let generated = include_str!(concat!(env!("OUT_DIR"), "/foresight.h"));
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("include/foresight.h");
    if std::env::var_os("FORESIGHT_BLESS").is_some() {
        std::fs::write(&path, generated).unwrap();
    }
    let checked_in = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        checked_in == generated,
        "core/ffi/include/foresight.h is stale: regenerate it with \
         `FORESIGHT_BLESS=1 cargo test -p foresight-ffi --test header`"
    );
}
