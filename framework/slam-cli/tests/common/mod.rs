//! What the command-line tests share: the `slam` binary under test, the repository root,
//! running a command to its exit status and combined output, a seeded `slam run`, and
//! reading what a run wrote (its trajectory, its `run.json`).
#![allow(dead_code)] // each test binary uses its own subset

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use slam_core::Pose2;

pub fn slam() -> Command {
    Command::new(env!("CARGO_BIN_EXE_slam"))
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `slam run PIPELINE --input INPUT --seed 1 --quiet --out OUT EXTRA…`, the pipeline named
/// relative to the repository root.
pub fn slam_run(pipeline: &str, input: &str, out: &Path, extra: &[&str]) -> Command {
    let mut cmd = slam();
    cmd.arg("run")
        .arg(repo().join(pipeline))
        .args(["--input", input, "--seed", "1", "--quiet", "--out"])
        .arg(out)
        .args(extra);
    cmd
}

/// A trajectory file's (stamp, pose) pairs, read as the project reads TUM files.
pub fn tum_poses(path: &Path) -> Vec<(f64, Pose2)> {
    slam_io::read_tum(path)
        .unwrap_or_else(|e| panic!("{e}"))
        .into_iter()
        .map(|p| (p.stamp, p.pose))
        .collect()
}

/// The `run.json` a run wrote into `dir`.
pub fn run_json(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap()
}

/// The detection of `quirk` in a run.json's `input` section (panics when it has none).
pub fn detection<'a>(input: &'a serde_json::Value, quirk: &str) -> &'a serde_json::Value {
    input["detections"]
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["quirk"] == quirk)
        .unwrap_or_else(|| panic!("no {quirk} detection: {input}"))
}

/// Runs `cmd` with no input: (succeeded, stdout + stderr).
pub fn run(cmd: &mut Command) -> (bool, String) {
    let out = cmd.stdin(Stdio::null()).output().expect("the command runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr),
    )
}

/// Runs `cmd`, which must succeed; its stdout + stderr.
pub fn run_ok(cmd: &mut Command) -> String {
    let (ok, text) = run(cmd);
    assert!(ok, "{cmd:?} failed:\n{text}");
    text
}

/// Waits for `child`, killing it and failing the test if it runs longer than `limit` (a hang
/// is a failure, not a stuck test).
pub fn wait_or_fail(
    child: &mut std::process::Child,
    limit: std::time::Duration,
    what: &dyn std::fmt::Debug,
) -> std::process::ExitStatus {
    let start = std::time::Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if start.elapsed() > limit {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("{what:?} still running after {limit:?}");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}
