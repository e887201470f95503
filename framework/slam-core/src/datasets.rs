//! Where the benchmark datasets live: `SLAM_DATA_DIR`, defaulting to `../shared/datasets`
//! beside the repository. Data is used by path and never copied into the repository.

use std::path::PathBuf;

/// The dataset root, whether or not it exists.
pub fn dataset_root() -> PathBuf {
    if let Some(dir) = std::env::var_os("SLAM_DATA_DIR") {
        return PathBuf::from(dir);
    }
    // framework/slam-core → repository root → its sibling `shared/datasets`.
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let beside_repo = repo.join("../shared/datasets");
    if beside_repo.exists() {
        return beside_repo;
    }
    PathBuf::from("../shared/datasets")
}

/// Said wherever a dataset file is missing: where to point `slam`, and where to get the data.
pub const MISSING_DATA_HINT: &str = "set SLAM_DATA_DIR to the datasets folder; docs/data.md lists every benchmark log, relations file and pose graph with its public source and licence";

/// A one-line error for a file given on the command line that does not exist, with
/// [`MISSING_DATA_HINT`].
pub fn missing_file(what: &str, path: &std::path::Path) -> String {
    format!(
        "{what} {}: no such file or directory ({MISSING_DATA_HINT})",
        path.display()
    )
}

/// The path of a file below the dataset root, or a one-line explanation of why it is missing.
pub fn dataset_file(relative: &str) -> Result<PathBuf, String> {
    let root = dataset_root();
    let path = root.join(relative);
    if path.exists() {
        Ok(path)
    } else {
        Err(format!(
            "dataset file {} not found under {} ({MISSING_DATA_HINT})",
            relative,
            root.display()
        ))
    }
}

/// For tests: the path of a dataset file, panicking with a clear message when it is missing.
/// Tests that need real data fail rather than pass silently without it.
pub fn require_dataset(relative: &str) -> PathBuf {
    dataset_file(relative).unwrap_or_else(|e| panic!("{e}"))
}
