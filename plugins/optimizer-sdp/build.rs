//! clarabel's PSD cone calls BLAS and LAPACK (dsyevr, dgemm, dsyrk, …) through the `blas` and
//! `lapack` crates, which only declare the symbols. They come from the system OpenBLAS, whose
//! Debian build (libopenblas-dev) carries LAPACK as well. `SLAM_BLAS_LIB` names another library
//! (e.g. `blas` and `lapack` of netlib, comma-separated).

fn main() {
    println!("cargo:rerun-if-env-changed=SLAM_BLAS_LIB");
    let libs = std::env::var("SLAM_BLAS_LIB").unwrap_or_else(|_| "openblas".to_string());
    for lib in libs.split(',').map(str::trim).filter(|l| !l.is_empty()) {
        println!("cargo:rustc-link-lib=dylib={lib}");
    }
}
