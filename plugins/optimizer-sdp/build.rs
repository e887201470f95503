//! With the `sdp` feature, link the system OpenBLAS, which defines the BLAS and LAPACK symbols
//! that clarabel's PSD cone calls (Debian `libopenblas-dev` carries both).
//!
//! pkg-config first, for systems that keep it off the linker's path; then plain `-lopenblas`.
//! This is what `openblas-src`'s `system` feature does, without its build dependency on a
//! downloader and a TLS stack (aws-lc, a C build) that `system` never uses.

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    #[cfg(feature = "sdp")]
    if pkg_config::probe_library("openblas").is_err() {
        println!("cargo:rustc-link-lib=dylib=openblas");
    }
}
