//! The everyday conventions of the command line: exit statuses, machine-readable output,
//! completions, the version's commit, run.json's provenance, and the alignments of `slam eval`.

mod common;

use std::path::Path;

use common::{repo, slam};

/// (exit status, stdout, stderr)
fn outcome(cmd: &mut std::process::Command) -> (i32, String, String) {
    let out = cmd
        .stdin(std::process::Stdio::null())
        .output()
        .expect("slam runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn short_run(input: &str, dir: &Path) -> std::process::Command {
    let mut cmd = slam();
    cmd.arg("run")
        .arg(repo().join("pipelines/tinyslam.toml"))
        .args(["--input", input, "--max-scans", "40", "-q", "--out"])
        .arg(dir);
    cmd
}

fn short_sim_run(dir: &Path) -> std::process::Command {
    short_run("sim", dir)
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn exit_statuses_tell_usage_from_failed_work() {
    // Usage: an unknown flag (clap), a malformed value parsed by slam itself.
    let (code, _, _) = outcome(slam().args(["run", "--no-such-flag"]));
    assert_eq!(code, 2);
    let dir = tempfile::tempdir().unwrap();
    let (code, _, err) = outcome(short_sim_run(dir.path()).args(["--scan-delay", "soon"]));
    assert_eq!(code, 2, "{err}");
    // Failed work: a missing input names the data documentation.
    let (code, _, err) = outcome(&mut short_run("no/such/dir/intel.orig.bag", dir.path()));
    assert_eq!(code, 1, "{err}");
    assert!(
        err.trim().lines().count() == 1
            && err.contains("no/such/dir/intel.orig.bag")
            && err.contains("docs/data.md"),
        "{err}"
    );
    let (code, _, err) = outcome(
        slam()
            .args(["eval", "--trajectory"])
            .arg(dir.path().join("none.tum"))
            .args(["--relations", "none.relations"]),
    );
    assert_eq!(code, 1, "{err}");
    // `slam --help` documents them.
    let (code, help, _) = outcome(slam().arg("--help"));
    assert_eq!(code, 0);
    assert!(
        help.contains("Exit status:") && help.contains("3  a plugin failed"),
        "{help}"
    );
}

#[test]
fn a_plugin_that_fails_during_a_run_has_its_own_exit_status_and_names_the_scan() {
    let lib = slam_tests::build_cdylib("matcher-example-dylib", "slam_matcher_example");
    let dir = tempfile::tempdir().unwrap();
    let pipeline = dir.path().join("faulty.toml");
    std::fs::write(
        &pipeline,
        format!(
            "extends = \"{}\"\n[scan_matcher]\nplugin = \"example_faulty\"\nlibrary = \"{}\"\non_call = 3\n",
            repo().join("pipelines/tinyslam.toml").display(),
            lib.display()
        ),
    )
    .unwrap();
    for (mode, what) in [
        ("error", "deliberate error on call 3"),
        ("panic", "panicked"),
    ] {
        let out = dir.path().join(mode);
        let (code, _, err) = outcome(
            slam()
                .arg("run")
                .arg(&pipeline)
                .args(["--input", "sim", "--max-scans", "40", "-q"])
                .args(["--set", &format!("scan_matcher.mode={mode}")])
                .arg("--out")
                .arg(&out),
        );
        assert_eq!(code, 3, "{mode}: {err}");
        assert!(
            err.trim().lines().count() == 1
                && err.contains("scan matcher plugin `example_faulty`")
                && err.contains(what)
                && err.contains("(scan ")
                && err.contains(", stamp "),
            "{mode}: {err}"
        );
        let run = read_json(&out.join("run.json"));
        assert_eq!(run["status"], "failed");
        assert!(
            run["error"].as_str().unwrap().contains("example_faulty"),
            "{run}"
        );
    }
}

#[test]
fn a_failed_run_does_not_leave_an_earlier_runs_results_beside_it() {
    let dir = tempfile::tempdir().unwrap();
    let (code, _, err) = outcome(&mut short_sim_run(dir.path()));
    assert_eq!(code, 0, "{err}");
    assert!(dir.path().join("trajectory.tum").exists());
    // The same directory, a run that fails after it was chosen.
    let (code, _, _) = outcome(short_sim_run(dir.path()).args(["--ground-truth", "missing.tum"]));
    assert_eq!(code, 1);
    for f in [
        "trajectory.tum",
        "trajectory_online.tum",
        "map.pgm",
        "map.png",
    ] {
        assert!(
            !dir.path().join(f).exists(),
            "{f} of the earlier run is still there"
        );
    }
    let run = read_json(&dir.path().join("run.json"));
    assert_eq!(run["status"], "failed", "{run}");
    assert!(
        run["error"].as_str().unwrap().contains("missing.tum"),
        "{run}"
    );
    assert!(run.get("evaluation").is_none(), "{run}");
}

#[test]
fn run_json_says_who_made_it_when_and_in_which_units() {
    let dir = tempfile::tempdir().unwrap();
    let (code, stdout, err) = outcome(short_sim_run(dir.path()).arg("--json"));
    assert_eq!(code, 0, "{err}");
    // --json prints what run.json holds.
    let printed: serde_json::Value = serde_json::from_str(&stdout).expect("stdout is JSON");
    let run = read_json(&dir.path().join("run.json"));
    assert_eq!(printed, run);
    assert_eq!(run["status"], "ok");
    let (_, version, _) = outcome(slam().arg("-V"));
    let version = version.trim().strip_prefix("slam ").unwrap().to_owned();
    assert_eq!(run["tool"], format!("slam {version}"));
    let args: Vec<&str> = run["command_line"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap())
        .collect();
    assert_eq!(
        &args[1..3],
        [
            "run",
            &*repo().join("pipelines/tinyslam.toml").to_string_lossy()
        ]
    );
    assert!(args.contains(&"--json"), "{args:?}");
    let started = run["started_at"].as_str().unwrap();
    let t = humantime::parse_rfc3339(started).expect("RFC 3339");
    let age = std::time::SystemTime::now().duration_since(t).unwrap();
    assert!(age.as_secs() < 600, "{started}");
    assert!(!run["host"].as_str().unwrap().is_empty());
    assert!(run["threads"].as_u64().unwrap() >= 1);
    let units = run["units"].as_object().unwrap();
    for k in ["lengths", "pose_headings", "rotation_errors", "times"] {
        assert!(units.contains_key(k), "{units:?}");
    }
    assert!(units["pose_headings"].as_str().unwrap().starts_with("rad"));
    assert!(
        units["rotation_errors"]
            .as_str()
            .unwrap()
            .starts_with("deg")
    );
}

#[test]
fn the_version_names_the_commit_it_was_built_from() {
    let (code, version, _) = outcome(slam().arg("-V"));
    assert_eq!(code, 0);
    let head = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(repo())
        .output();
    match head {
        Ok(h) if h.status.success() => {
            let head = String::from_utf8_lossy(&h.stdout);
            assert!(version.contains(&head[..12]), "{version} vs HEAD {head}");
        }
        _ => assert!(
            version.contains("not built from a git checkout"),
            "{version}"
        ),
    }
}

#[test]
fn plugins_json_lists_every_plugin_with_typed_defaults() {
    let (code, text, err) = outcome(slam().args(["plugins", "--json"]));
    assert_eq!(code, 0, "{err}");
    let list: Vec<serde_json::Value> = serde_json::from_str(&text).expect("JSON");
    for stage in [
        "tracker",
        "scan_matcher",
        "cell_model",
        "fusion",
        "map_store",
        "optimizer",
    ] {
        assert!(list.iter().any(|p| p["stage"] == stage), "no {stage}");
    }
    let mc = list
        .iter()
        .find(|p| p["stage"] == "scan_matcher" && p["name"] == "monte_carlo")
        .expect("monte_carlo");
    let sigma = mc["params"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "sigma_xy")
        .expect("sigma_xy");
    // The same default and type as the text listing.
    let (_, listing, _) = outcome(slam().arg("plugins"));
    let default = sigma["default"].as_f64().expect("a number, not a string");
    assert!(
        listing.contains(&format!("sigma_xy = {default}  (float [0, 10])")),
        "{listing}"
    );
    assert_eq!(sigma["type"], "float");
}

#[test]
fn completions_are_printed_for_each_shell() {
    for (shell, marker) in [
        ("bash", "_slam()"),
        ("zsh", "#compdef slam"),
        ("fish", "complete -c slam"),
    ] {
        let (code, text, err) = outcome(slam().args(["completions", shell]));
        assert_eq!(code, 0, "{shell}: {err}");
        assert!(
            text.contains(marker) && text.contains("conformance"),
            "{shell}"
        );
    }
}

#[test]
fn eval_aligns_as_asked_and_says_how() {
    let dir = tempfile::tempdir().unwrap();
    // A ground truth and the same path at 1.1× scale, rotated and shifted: only a similarity
    // alignment takes the error away.
    let gt: Vec<String> = (0..50)
        .map(|i| {
            let t = i as f64 * 0.5;
            let (x, y) = (0.2 * t, (0.3 * t).sin());
            format!("{t} {x} {y} 0 0 0 0 1")
        })
        .collect();
    let (c, s) = (0.3f64.cos(), 0.3f64.sin());
    let est: Vec<String> = (0..50)
        .map(|i| {
            let t = i as f64 * 0.5;
            let (x, y) = (1.1 * 0.2 * t, 1.1 * (0.3 * t).sin());
            format!(
                "{t} {} {} 0 0 0 0 1",
                c * x - s * y + 2.0,
                s * x + c * y - 1.0
            )
        })
        .collect();
    let (g, e) = (dir.path().join("gt.tum"), dir.path().join("est.tum"));
    std::fs::write(&g, gt.join("\n") + "\n").unwrap();
    std::fs::write(&e, est.join("\n") + "\n").unwrap();
    let ate = |align: &[&str]| {
        let (code, text, err) = outcome(
            slam()
                .args(["eval", "--json", "--trajectory"])
                .arg(&e)
                .arg("--ground-truth")
                .arg(&g)
                .args(align),
        );
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        (
            v["ate"]["translation"]["rmse"].as_f64().unwrap(),
            v["ate"]["options"]["alignment"]
                .as_str()
                .unwrap()
                .to_owned(),
        )
    };
    let (se2, how) = ate(&[]);
    assert_eq!(how, "rigid");
    let (sim2, how) = ate(&["--align", "sim2"]);
    assert_eq!(how, "similarity");
    let (none, _) = ate(&["--align", "none"]);
    assert!(
        sim2 < 1e-9 && se2 > 0.01 && none > se2,
        "{sim2} {se2} {none}"
    );
    let (first, _) = ate(&["--align", "sim2", "--align-first", "5"]);
    assert!(first < 1e-9, "{first}");
    // The text output says which alignment it used.
    let (_, text, _) = outcome(
        slam()
            .args(["eval", "--trajectory"])
            .arg(&e)
            .arg("--ground-truth")
            .arg(&g)
            .args(["--align", "sim2"]),
    );
    assert!(text.contains("Sim(2) Umeyama alignment"), "{text}");
    // Without a reference, the usage error names both ways to give one.
    let (code, _, err) = outcome(slam().args(["eval", "--trajectory"]).arg(&e));
    assert_eq!(code, 2);
    assert!(
        err.contains("--relations") && err.contains("--ground-truth"),
        "{err}"
    );
}
