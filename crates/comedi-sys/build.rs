//! Links libcomedi only when the `link` feature is on; the bindings themselves are committed
//! (see `scripts/gen-comedi-bindings.sh`), so no libclang is needed here.

fn main() {
    println!("cargo:rerun-if-env-changed=COMEDI_LIB_DIR");
    if std::env::var_os("CARGO_FEATURE_LINK").is_none() {
        return;
    }
    if let Some(dir) = std::env::var_os("COMEDI_LIB_DIR") {
        println!("cargo:rustc-link-search=native={}", dir.to_string_lossy());
    }
    // Debian puts libcomedi.so (from libcomedi-dev) in /usr/lib, which the linker searches.
    println!("cargo:rustc-link-lib=dylib=comedi");
}
