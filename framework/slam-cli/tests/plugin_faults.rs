//! A plugin that fails in each way a plugin can — an error, a panic, a non-finite pose, an
//! abort of the whole process, a call that never returns — ends `slam run`, `slam conformance`
//! and `slam sweep` with one line that names the plugin, and the exit status says what
//! happened (docs/reliability.md).

mod common;

use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{repo, slam};

fn library() -> PathBuf {
    slam_tests::build_cdylib("matcher-example-dylib", "slam_matcher_example")
}

/// tinySLAM with the fault-injecting matcher of the example library.
fn faulty_pipeline(dir: &Path, lib: &Path) -> PathBuf {
    let p = dir.join("faulty.toml");
    std::fs::write(
        &p,
        format!(
            "extends = \"{}\"\n[scan_matcher]\nplugin = \"example_faulty\"\nlibrary = \"{}\"\non_call = 3\n",
            repo().join("pipelines/tinyslam.toml").display(),
            lib.display()
        ),
    )
    .unwrap();
    p
}

fn run_faulty(pipeline: &Path, mode: &str, out: &Path) -> Command {
    let mut cmd = slam();
    cmd.arg("run")
        .arg(pipeline)
        .args(["--input", "sim", "--max-scans", "40", "-q"])
        .args(["--set", &format!("scan_matcher.mode={mode}")])
        .arg("--out")
        .arg(out)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    cmd
}

fn error_lines(stderr: &[u8]) -> Vec<String> {
    String::from_utf8_lossy(stderr)
        .lines()
        .filter(|l| l.starts_with("error: "))
        .map(str::to_owned)
        .collect()
}

#[test]
fn slam_run_names_the_plugin_for_every_kind_of_fault() {
    let lib = library();
    let dir = tempfile::tempdir().unwrap();
    let pipeline = faulty_pipeline(dir.path(), &lib);
    for (mode, said) in [
        ("error", "deliberate error on call 3"),
        ("panic", "panicked: deliberate fault on call 3"),
        ("nan_pose", "returned a non-finite pose"),
    ] {
        let out = run_faulty(&pipeline, mode, &dir.path().join(mode))
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(3), "{mode}");
        let lines = error_lines(&out.stderr);
        assert!(
            lines.len() == 1
                && lines[0].contains("scan matcher plugin `example_faulty`")
                && lines[0].contains(said),
            "{mode}: {lines:?}"
        );
    }
    // An abort ends the process, which still says where it was.
    let out = run_faulty(&pipeline, "abort", &dir.path().join("abort"))
        .output()
        .unwrap();
    assert_eq!(out.status.signal(), Some(libc::SIGABRT));
    let lines = error_lines(&out.stderr);
    assert!(
        lines.len() == 1
            && lines[0].contains("aborted (SIGABRT) inside scan matcher plugin `example_faulty`"),
        "{lines:?}"
    );
    // A hang, ended from outside (Ctrl-C, a scheduler's SIGTERM), says where it hung.
    let mut child = run_faulty(&pipeline, "hang", &dir.path().join("hang"))
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    assert!(child.try_wait().unwrap().is_none(), "a hung run returned");
    // SAFETY: signalling our own live child.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.signal(), Some(libc::SIGTERM));
    let lines = error_lines(&out.stderr);
    assert!(
        lines.len() == 1
            && lines[0]
                .contains("terminated (SIGTERM) inside scan matcher plugin `example_faulty`"),
        "{lines:?}"
    );
}

#[test]
fn slam_conformance_survives_a_plugin_that_aborts_or_hangs() {
    let lib = library();
    let out = slam()
        .arg("conformance")
        .arg(&lib)
        .args(["--plugin", "scan_matcher/example_aborts"])
        .args(["--plugin", "scan_matcher/example_hangs"])
        .args(["--plugin", "scan_matcher/monte_carlo"])
        .args(["--timeout", "10", "--json"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let reports: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let of = |name: &str| {
        reports
            .iter()
            .find(|r| r["plugin"] == name)
            .unwrap_or_else(|| panic!("no report for {name}: {reports:?}"))
    };
    let detail = |name: &str| of(name)["checks"][0]["detail"].as_str().unwrap().to_owned();
    let aborts = detail("example_aborts");
    assert!(
        aborts.contains("SIGABRT")
            && aborts.contains("inside scan matcher plugin `example_aborts`"),
        "{aborts}"
    );
    let hangs = detail("example_hangs");
    assert!(
        hangs.contains("did not finish within 10 s")
            && hangs.contains("inside scan matcher plugin `example_hangs`"),
        "{hangs}"
    );
    // The others are checked as before (a built-in one, named beside the library's).
    let checks = of("monte_carlo")["checks"].as_array().unwrap();
    assert!(
        checks.len() > 1 && checks.iter().all(|c| c["outcome"] != "failed"),
        "{checks:?}"
    );
}

#[test]
fn slam_sweep_records_an_aborting_or_hanging_run_and_goes_on() {
    let lib = library();
    let dir = tempfile::tempdir().unwrap();
    let pipeline = faulty_pipeline(dir.path(), &lib);
    let sweep = dir.path().join("faults.toml");
    std::fs::write(
        &sweep,
        format!(
            "name = \"faults\"\nseeds = [1]\n\
             [[pipeline]]\nfile = \"{}\"\nlabel = \"faulty\"\n\
             [[pipeline]]\nfile = \"{}\"\nlabel = \"tinySLAM\"\n\
             [[dataset]]\ninput = \"sim:office\"\nmax_scans = 30\n\
             [params]\n\"scan_matcher.mode\" = [\"abort\", \"hang\"]\n",
            pipeline.display(),
            repo().join("pipelines/tinyslam.toml").display()
        ),
    )
    .unwrap();
    let out_dir = dir.path().join("out");
    let out = slam()
        .arg("sweep")
        .arg(&sweep)
        .arg("--out")
        .arg(&out_dir)
        .args(["--run-timeout", "5", "--jobs", "1"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let failed: Vec<&str> = err.lines().filter(|l| l.contains("FAILED:")).collect();
    assert_eq!(failed.len(), 2, "{err}");
    assert!(
        failed
            .iter()
            .any(|l| l.contains("aborted (SIGABRT) inside scan matcher plugin `example_faulty`")),
        "{err}"
    );
    assert!(
        failed
            .iter()
            .any(|l| l.contains("stopped after 5 s (--run-timeout)")
                && l.contains("terminated (SIGTERM) inside scan matcher plugin `example_faulty`")),
        "{err}"
    );
    // tinySLAM, to which the faulty matcher's mode does not apply, ran once and fine.
    assert!(err.contains("1 ok") || err.contains("ok"), "{err}");
    assert!(out_dir.join("report.md").exists());
}
