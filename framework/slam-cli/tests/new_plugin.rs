//! `slam new-plugin` end to end, as a plugin author uses it: the generated crates of every
//! stage kind build out of tree against the framework, pass their own conformance test
//! without building the host, the engine or the log readers (no faer, mcap or lz4 in their
//! dependency tree), and their cdylibs are loaded by `slam plugins`, `slam conformance` and
//! `slam run`.
//!
//! The crates are generated at a fixed place under the target directory and built one after
//! the other with it as their target directory, so that their dependencies are compiled once
//! per target directory (the first kind's build compiles them; the others only their plugin).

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

/// Generates, tests and builds a skeleton; returns (crate dir, library path, seconds of its
/// `cargo test`).
fn skeleton(kind: &str, name: &str) -> (PathBuf, PathBuf, f64) {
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
    // Its dependencies: the plugin SDK and the slim conformance kit, not the framework.
    let tree = run_ok(
        Command::new(env!("CARGO"))
            .args(["tree", "--offline", "-e", "normal,dev", "--prefix", "none"])
            .current_dir(&dir),
    );
    for heavy in [
        "faer",
        "mcap",
        "lz4",
        "rusqlite",
        "slam-io",
        "slam-host",
        "slam-engine",
    ] {
        assert!(
            !tree.lines().any(|l| l.starts_with(&format!("{heavy} "))),
            "{kind}: {heavy} in the skeleton's dependencies:\n{tree}"
        );
    }
    assert!(tree.contains("slam-conformance-core"), "{tree}");
    // Its own test: the conformance checks on the statically linked plugin.
    let started = std::time::Instant::now();
    let text = run_ok(&mut cargo(&dir, &["test"]));
    let seconds = started.elapsed().as_secs_f64();
    assert!(
        text.contains(&format!("conforms_to_the_{kind}_contract ... ok")),
        "{text}"
    );
    assert!(
        text.contains("parameters_have_defaults_and_ranges ... ok"),
        "{text}"
    );
    assert!(
        text.contains("conforms_alike_through_the_abi_adapters ... ok"),
        "{text}"
    );
    run_ok(&mut cargo(&dir, &["build", "--lib"]));
    let lib = profile.join(format!(
        "{}{name}{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    ));
    assert!(lib.is_file(), "{} was not built", lib.display());
    (dir, lib, seconds)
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
    // The pipeline the pipeline-level checks used (none for an optimizer, checked on graphs).
    assert_eq!(
        text.contains("reference pipeline: pipelines/tinyslam.toml"),
        name != "my_optimizer",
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

/// (kind, plugin name, a parameter `slam plugins` lists with its default).
const SKELETONS: [(&str, &str, &str); 6] = [
    ("tracker", "my_tracker", "min_travel = 0.2"),
    ("scan_matcher", "my_matcher", "step_xy = 0.05"),
    ("cell_model", "my_cells", "miss_weight = 1.0"),
    ("fusion", "my_fusion", "max_correction = 0.3"),
    ("map_store", "my_store", "resolution = 0.05"),
    ("optimizer", "my_optimizer", "max_nodes = 1000"),
];

#[test]
fn a_generated_plugin_of_every_kind_builds_conforms_and_maps() {
    let mut timings = Vec::new();
    for (kind, name, param) in SKELETONS {
        let (dir, lib, seconds) = skeleton(kind, name);
        timings.push(format!("{kind} {seconds:.1} s"));
        let run = through_the_host(name, &dir, &lib, param);
        let ate = run["evaluation"]["ate"]["translation"]["rmse"]
            .as_f64()
            .unwrap();
        if kind == "optimizer" {
            // In Cartographer's pipeline: the graph is optimised.
            assert!(run["optimizations"].as_u64().unwrap() >= 1, "{run}");
            assert!(ate <= 0.2, "{kind}: ATE RMSE {ate:.3} m");
        } else {
            // The conformance bound of the reference pipeline (docs/writing-a-plugin.md).
            assert!(ate <= 0.15, "{kind}: ATE RMSE {ate:.3} m");
        }
    }
    // The first kind's `cargo test` compiles the shared dependencies, the others only their
    // plugin and test.
    println!("skeleton `cargo test` times: {}", timings.join(", "));
}

#[test]
fn bad_requests_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    for (args, expected) in [
        (vec!["matcher", "x"], "no skeleton for stage kind `matcher`"),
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
