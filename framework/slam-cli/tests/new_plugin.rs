//! `slam new-plugin` end to end, as a plugin author uses it: the generated crates (a scan
//! matcher and an optimizer) build out of tree against the framework, pass their own
//! conformance test, and their cdylibs are loaded by `slam plugins`, `slam conformance` and
//! `slam run`.
//!
//! The crates are generated at a fixed place under the target directory and built with it as
//! their target directory, so that their dependencies are compiled once per target directory
//! (the first run of this test costs a few minutes of compiling; later runs seconds).

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{run, run_ok, slam};

/// (target directory, profile directory in it) of the running test.
fn target_dirs() -> (PathBuf, PathBuf) {
    // <target>/<profile>/deps/<test binary>
    let exe = std::env::current_exe().unwrap();
    let profile = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    (profile.parent().unwrap().to_path_buf(), profile)
}

fn cargo(dir: &Path, args: &[&str]) -> Command {
    let (target, profile) = target_dirs();
    let mut c = Command::new(env!("CARGO"));
    c.arg(args[0])
        .arg("--offline")
        .env("CARGO_TARGET_DIR", &target)
        .current_dir(dir);
    if profile.ends_with("release") {
        c.arg("--release");
    }
    c.args(&args[1..]);
    c
}

/// Generates, tests and builds a skeleton; returns (crate dir, library path).
fn skeleton(kind: &str, name: &str) -> (PathBuf, PathBuf) {
    let (target, profile) = target_dirs();
    let dir = target.join("new-plugin-skeletons").join(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).unwrap();
    }
    let text = run_ok(slam().args(["new-plugin", kind, name, "--dir"]).arg(&dir));
    assert!(
        text.contains(&format!("created {kind} plugin `{name}`")),
        "{text}"
    );
    for f in [
        "Cargo.toml",
        "Cargo.lock",
        "src/lib.rs",
        "tests/conformance.rs",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    // Formatted as `cargo fmt` would.
    run_ok(
        Command::new(env!("CARGO"))
            .args(["fmt", "--check"])
            .current_dir(&dir),
    );
    // Its own test: the conformance checks on the statically linked plugin.
    let text = run_ok(&mut cargo(&dir, &["test"]));
    assert!(
        text.contains(&format!("conforms_to_the_{kind}_contract ... ok")),
        "{text}"
    );
    assert!(
        text.contains("parameters_have_defaults_and_ranges ... ok"),
        "{text}"
    );
    run_ok(&mut cargo(&dir, &["build", "--lib"]));
    let lib = profile.join(format!(
        "{}{name}{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    ));
    assert!(lib.is_file(), "{} was not built", lib.display());
    (dir, lib)
}

/// The library through the host: listed with its parameters, conforming, and mapping.
fn through_the_host(name: &str, dir: &Path, lib: &Path, param: &str) -> serde_json::Value {
    let text = run_ok(slam().arg("plugins").arg("--library").arg(lib));
    assert!(text.contains(&format!("{name} 0.1.0")), "{text}");
    assert!(text.contains(param), "{text}");

    let text = run_ok(slam().arg("conformance").arg(lib));
    assert!(
        text.contains(&format!("plugin `{name}` ({}): conforms", lib.display())),
        "{text}"
    );

    let out = tempfile::tempdir().unwrap();
    run_ok(
        slam()
            .arg("run")
            .arg(dir.join("pipeline.toml"))
            .arg("--plugin-dir")
            .arg(lib.parent().unwrap())
            .args(["--input", "sim:office", "--max-scans", "300", "--seed", "1"])
            .arg("--out")
            .arg(out.path())
            .arg("--quiet"),
    );
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("run.json")).unwrap())
            .unwrap();
    let stage = run["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["plugin"] == name)
        .unwrap_or_else(|| panic!("{name} not in run.json: {run}"));
    assert_eq!(stage["origin"].as_str(), lib.to_str(), "{stage}");
    run
}

#[test]
fn a_generated_scan_matcher_builds_conforms_and_maps() {
    let (dir, lib) = skeleton("scan_matcher", "my_matcher");
    let run = through_the_host("my_matcher", &dir, &lib, "step_xy = 0.05");
    // The conformance bound of the reference pipeline (docs/writing-a-plugin.md).
    let ate = run["evaluation"]["ate"]["translation"]["rmse"]
        .as_f64()
        .unwrap();
    assert!(ate <= 0.15, "ATE RMSE {ate:.3} m");
}

#[test]
fn a_generated_optimizer_builds_conforms_and_closes_the_graph() {
    let (dir, lib) = skeleton("optimizer", "my_optimizer");
    let run = through_the_host("my_optimizer", &dir, &lib, "max_nodes = 1000");
    assert!(run["optimizations"].as_u64().unwrap() >= 1, "{run}");
    let ate = run["evaluation"]["ate"]["translation"]["rmse"]
        .as_f64()
        .unwrap();
    assert!(ate <= 0.2, "ATE RMSE {ate:.3} m");
}

#[test]
fn bad_requests_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    for (args, expected) in [
        (
            vec!["map_store", "x"],
            "no skeleton for stage kind `map_store`",
        ),
        (vec!["scan_matcher", "My-Matcher"], "is not a plugin name"),
        (
            vec!["scan_matcher", "monte_carlo"],
            "already called `monte_carlo`",
        ),
    ] {
        let (ok, text) = run(slam()
            .arg("new-plugin")
            .args(&args)
            .arg("--dir")
            .arg(dir.path().join("p")));
        assert!(!ok, "{args:?}: {text}");
        assert_eq!(text.lines().count(), 1, "{text}");
        assert!(text.contains(expected), "{text}");
    }
    assert!(!dir.path().join("p").exists());
}
