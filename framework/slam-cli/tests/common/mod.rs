//! What the command-line tests share: the `slam` binary under test, the repository root, and
//! running a command to its exit status and combined output.
#![allow(dead_code)] // each test binary uses its own subset

use std::path::PathBuf;
use std::process::{Command, Stdio};

pub fn slam() -> Command {
    Command::new(env!("CARGO_BIN_EXE_slam"))
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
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
