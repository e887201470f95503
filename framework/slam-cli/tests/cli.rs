//! The `slam` binary end to end.

use std::path::Path;
use std::process::Command;

mod common;
use common::{repo, run_json, slam};

fn run_ok(cmd: &mut Command) -> (String, String) {
    let out = cmd.output().expect("slam runs");
    let (so, se) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "slam failed:\n{se}");
    (so, se)
}

/// `slam eval --trajectory TRAJECTORY`, to be completed.
fn eval_of(trajectory: &Path) -> Command {
    let mut cmd = slam();
    cmd.arg("eval").arg("--trajectory").arg(trajectory);
    cmd
}

fn run_err(cmd: &mut Command) -> String {
    let out = cmd.output().expect("slam runs");
    assert!(!out.status.success(), "slam should have failed");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn lines(p: &Path) -> usize {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .count()
}

#[test]
fn run_on_the_simulator_writes_every_output() {
    let dir = tempfile::tempdir().unwrap();
    let (_, err) = run_ok(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/tinyslam.toml"))
            .args(["--max-scans", "150", "--out"])
            .arg(dir.path()),
    );
    assert!(
        err.contains("150 scans") && err.contains("ATE RMSE"),
        "summary line: {err}"
    );
    for f in [
        "trajectory.tum",
        "trajectory_online.tum",
        "ground_truth.tum",
        "map.pgm",
        "map.yaml",
        "map.png",
        "run.json",
    ] {
        assert!(dir.path().join(f).exists(), "{f} missing");
    }
    assert_eq!(lines(&dir.path().join("trajectory.tum")), 150);
    let pgm = std::fs::read(dir.path().join("map.pgm")).unwrap();
    assert!(pgm.starts_with(b"P5"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("run.json")).unwrap())
            .unwrap();
    assert_eq!(json["scans"], 150);
    assert_eq!(json["seed"], 0);
    assert!(
        json["pipeline_toml"].as_str().unwrap().contains("sigma_xy"),
        "defaults filled in"
    );
    assert_eq!(json["stages"].as_array().unwrap().len(), 6);
    assert!(
        json["evaluation"]["ate"]["translation"]["rmse"]
            .as_f64()
            .unwrap()
            < 0.3
    );
    let yaml = std::fs::read_to_string(dir.path().join("map.yaml")).unwrap();
    assert!(
        yaml.contains("image: map.pgm") && yaml.contains("resolution: 0.05"),
        "{yaml}"
    );
}

/// `--map-modes scale,raw` writes the map in map_server's other modes beside the trinary one:
/// both read back to the run's probabilities, and classified by the YAML's thresholds they
/// give the trinary map cell for cell.
#[test]
fn a_time_window_runs_on_that_part_of_the_log_only() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/odometry.toml"))
            .args(["--time-window", "4..9", "--quiet", "--out"])
            .arg(dir.path()),
    );
    let stamps: Vec<f64> = std::fs::read_to_string(dir.path().join("trajectory.tum"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().next().unwrap().parse().unwrap())
        .collect();
    let (first, last) = (stamps[0], *stamps.last().unwrap());
    let whole = dir.path().join("whole");
    run_ok(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/odometry.toml"))
            .args(["--max-scans", "3", "--quiet", "--out"])
            .arg(&whole),
    );
    let t0: f64 = std::fs::read_to_string(whole.join("trajectory.tum"))
        .unwrap()
        .lines()
        .find(|l| !l.starts_with('#'))
        .and_then(|l| l.split_whitespace().next()?.parse().ok())
        .unwrap();
    // The simulator's scans come at 10 Hz or faster.
    assert!(
        (4.0..4.2).contains(&(first - t0)) && (8.8..9.0).contains(&(last - t0)),
        "{first} .. {last} after {t0}"
    );
    let err = run_err(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/odometry.toml"))
            .args(["--time-window", "9..4", "--out"])
            .arg(dir.path().join("bad")),
    );
    assert!(err.contains("time window `9..4`"), "{err}");
}

#[test]
fn the_map_is_written_in_every_map_server_mode_asked_for() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/tinyslam.toml"))
            .args([
                "--max-scans",
                "60",
                "-q",
                "--map-modes",
                "scale,raw",
                "--out",
            ])
            .arg(dir.path()),
    );
    let json = run_json(dir.path());
    let files: Vec<&str> = json["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    for f in [
        "map_scale.png",
        "map_scale.yaml",
        "map_raw.pgm",
        "map_raw.yaml",
    ] {
        assert!(
            files.contains(&f) && dir.path().join(f).exists(),
            "{f}: {files:?}"
        );
    }
    let read = |f: &str| slam_io::read_map_server(&dir.path().join(f)).unwrap().0;
    let (trinary, scale, raw) = (
        read("map.yaml"),
        read("map_scale.yaml"),
        read("map_raw.yaml"),
    );
    let classes = |m: &slam_io::OccupancyImage| -> Vec<i8> {
        m.cells
            .iter()
            .map(|&p| match p {
                p if p > 0.65 => 1,
                p if p < 0.196 => 0,
                _ => -1,
            })
            .collect()
    };
    assert_eq!(raw.cells.len(), trinary.cells.len());
    let (t, r) = (classes(&trinary), classes(&raw));
    let differ = t.iter().zip(&r).filter(|(a, b)| a != b).count();
    // Only cells within raw's 0.005 rounding of a threshold may change class.
    assert!(differ * 1000 <= t.len(), "{differ} of {} cells", t.len());
    let between = raw.cells.iter().filter(|p| **p > 0.2 && **p < 0.65).count();
    assert!(
        between > 0,
        "raw keeps the probabilities between the thresholds"
    );
    let unknown_differ = scale
        .cells
        .iter()
        .zip(&raw.cells)
        .filter(|(a, b)| a.is_nan() != b.is_nan())
        .count();
    assert_eq!(
        unknown_differ, 0,
        "scale and raw have the same unknown cells"
    );
    let worst = scale
        .cells
        .iter()
        .zip(&raw.cells)
        .filter(|(a, b)| !a.is_nan() && !b.is_nan())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    // Raw rounds to 0.005, scale to 1/510.
    assert!(
        worst <= 0.005 + 1.0 / 510.0 + 1e-6,
        "scale and raw agree to their rounding: {worst}"
    );
}

#[test]
fn same_seed_gives_byte_identical_trajectory_file() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    for d in [&a, &b] {
        run_ok(
            slam()
                .arg("run")
                .arg(repo().join("pipelines/tinyslam.toml"))
                .args(["--max-scans", "120", "--seed", "5", "--quiet", "--out"])
                .arg(d.path()),
        );
    }
    let ta = std::fs::read(a.path().join("trajectory.tum")).unwrap();
    let tb = std::fs::read(b.path().join("trajectory.tum")).unwrap();
    assert_eq!(ta, tb);
}

#[test]
fn check_prints_the_resolved_pipeline_and_refuses_bad_ones() {
    let (out, err) = run_ok(
        slam()
            .arg("check")
            .arg(repo().join("pipelines/tinyslam-improved.toml")),
    );
    assert!(
        out.contains("[cell_model]") && out.contains("plugin = \"mean_probability\""),
        "{out}"
    );
    assert!(err.contains("ok"));
    let e = run_err(
        slam()
            .arg("check")
            .arg(repo().join("pipelines/tinyslam.toml"))
            .args(["--set", "cell_model.hole_width=-1"]),
    );
    assert!(
        e.starts_with("error: --set cell_model.hole_width=-1:") && e.lines().count() == 1,
        "{e}"
    );
}

#[test]
fn check_and_run_warn_about_degenerate_combinations_before_running() {
    let warning = "warning: ";
    // `slam check`: one line per warning, naming both stages; the pipeline still passes.
    let (_, err) = run_ok(
        slam()
            .arg("check")
            .arg(repo().join("pipelines/gmapping.toml"))
            .args(["--set", "tracker.plugin=odometry"]),
    );
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with(warning)).collect();
    assert!(
        lines.len() == 1
            && lines[0].contains("map store plugin `particles`")
            && lines[0].contains("tracker plugin `odometry`")
            && lines[0].ends_with("(identical-hypotheses)"),
        "{err}"
    );
    assert!(err.contains("ok, with 1 warning"), "{err}");
    // `slam run` says it before the run starts (first line, even with --quiet) and keeps it
    // in run.json.
    let dir = tempfile::tempdir().unwrap();
    let (_, err) = run_ok(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/tinyslam.toml"))
            .args(["--set", "optimizer.plugin=sparse_pose_adjustment"])
            .args(["--max-scans", "20", "--quiet", "--out"])
            .arg(dir.path()),
    );
    let first = err.lines().next().unwrap_or_default();
    assert!(
        first.starts_with(warning)
            && first.contains("optimizer plugin `sparse_pose_adjustment` never runs")
            && first.contains("map store plugin `single`"),
        "{err}"
    );
    let recorded = run_json(dir.path())["pipeline_warnings"].to_string();
    assert!(recorded.contains("optimizer-without-graphs"), "{recorded}");
    // A shipped pipeline is quiet.
    let (_, err) = run_ok(
        slam()
            .arg("check")
            .arg(repo().join("pipelines/tinyslam.toml")),
    );
    assert!(!err.contains(warning), "{err}");
}

#[test]
fn plugins_lists_every_stage_with_defaults() {
    let (out, _) = run_ok(slam().arg("plugins"));
    for t in [
        "[tracker]",
        "[scan_matcher]",
        "[cell_model]",
        "[fusion]",
        "[map_store]",
        "[optimizer]",
    ] {
        assert!(out.contains(t), "{t} missing");
    }
    assert!(
        out.contains("monte_carlo") && out.contains("sigma_xy = 0.1"),
        "{out}"
    );
}

#[test]
fn bad_input_is_a_one_line_error() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("broken.log");
    std::fs::write(
        &log,
        "ODOM 0 0 0 0 0 0 1.0 host 1.0\nFLASER 180 1.0 2.0 1.1 host 1.1\n",
    )
    .unwrap();
    let e = run_err(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/tinyslam.toml"))
            .arg("--input")
            .arg(&log)
            .arg("--out")
            .arg(dir.path().join("o")),
    );
    assert!(e.contains("broken.log:2"), "{e}");
    assert_eq!(e.trim_end().lines().count(), 1, "{e}");
    let e = run_err(slam().arg("run").arg(repo().join("pipelines/nope.toml")));
    assert!(e.contains("nope.toml"), "{e}");
}

#[test]
fn eval_prints_both_relations_variants() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/odometry.toml"))
            .args(["--max-scans", "50", "--quiet", "--out"])
            .arg(dir.path()),
    );
    let (out, _) = run_ok(
        eval_of(&dir.path().join("trajectory.tum"))
            .arg("--ground-truth")
            .arg(dir.path().join("ground_truth.tum")),
    );
    assert!(out.contains("ATE") || out.contains("ate"), "{out}");
}

#[test]
fn conformance_reports_and_its_exit_status_says_whether_plugins_conform() {
    let out = slam()
        .args([
            "conformance",
            "--plugin",
            "optimizer/none",
            "--plugin",
            "cell_model/tinyslam_blend",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(
        text.contains("optimizer plugin `none` (built-in): FAILS"),
        "{text}"
    );
    assert!(text.contains("FAIL recovers a simulated loop"), "{text}");
    // The pipeline the pipeline-level checks ran in, named before the reports.
    assert!(
        text.starts_with(
            "reference pipeline: pipelines/tinyslam.toml (as built into this slam; each checked \
             stage replaces its own, with its defaults)\n  tracker odometry, scan_matcher \
             monte_carlo, cell_model tinyslam_blend, fusion matcher_pose, map_store single, \
             optimizer none\n"
        ),
        "{text}"
    );
    assert!(text.contains("ok   writes only its footprint"), "{text}");
    assert!(
        text.contains("grid cell model plugin `tinyslam_blend` (built-in): conforms"),
        "{text}"
    );

    let (json, _) = run_ok(slam().args(["conformance", "--plugin", "tracker/odometry", "--json"]));
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v[0]["plugin"], "odometry");
    assert!(
        v[0]["checks"]
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c["name"] == "bad odometry is an error"),
        "{json}"
    );
    assert!(
        v[0]["checks"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["outcome"] == "passed")
    );

    let e = run_err(slam().args(["conformance", "--plugin", "scan_matcher/nope"]));
    assert!(e.contains("no scan matcher plugin `nope`"), "{e}");
    let e = run_err(slam().args(["conformance", "--plugin", "matcher/x"]));
    assert!(e.contains("unknown stage kind `matcher`"), "{e}");
}

/// `run.json` of Cartographer on 300 scans of the loop world with `sets` overrides.
fn cartographer_loop_run(sets: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let mut cmd = slam();
    cmd.arg("run")
        .arg(repo().join("pipelines/cartographer.toml"))
        .args(["--input", "sim:loop", "--max-scans", "300", "-q"])
        // With the store's odometry edges (cartographer.toml drops them) the graph has
        // cycles from the first optimisation on, so F > 0 and the check means something.
        .args(["--set", "map_store.odometry_translation_weight=1e5"])
        .args(["--set", "map_store.odometry_rotation_weight=1e5"]);
    for s in sets {
        cmd.args(["--set", s]);
    }
    run_ok(cmd.arg("--out").arg(dir.path()));
    run_json(dir.path())
}

/// A build without BLAS (the default) refuses the relaxation before the run starts, with one
/// line that names the package and the feature, and writes no results (a run.json that says
/// it failed).
#[cfg(not(feature = "sdp"))]
#[test]
fn without_the_sdp_feature_the_relaxation_is_refused_before_the_run() {
    let dir = tempfile::tempdir().unwrap();
    for set in [
        "optimizer.plugin=sdp_relaxation",
        "optimizer.fallback=sdp_relaxation",
    ] {
        let e = run_err(
            slam()
                .arg("run")
                .arg(repo().join("pipelines/cartographer.toml"))
                .args([
                    "--input",
                    "sim:loop",
                    "--max-scans",
                    "20",
                    "-q",
                    "--set",
                    set,
                ])
                .arg("--out")
                .arg(dir.path()),
        );
        assert!(
            e.contains("sdp_relaxation is not in this build")
                && e.contains("libopenblas-dev")
                && e.contains("--features sdp")
                // One line of refusal; switching the plugin by --set may also warn about
                // the keys of the plugin it replaces.
                && e.trim().lines().filter(|l| !l.starts_with("warning:")).count() == 1,
            "{set}: {e}"
        );
        assert!(!dir.path().join("trajectory.tum").exists(), "{set}");
        assert_eq!(run_json(dir.path())["status"], "failed", "{set}");
    }
    let (listing, _) = run_ok(slam().arg("plugins"));
    assert!(listing.contains("NOT IN THIS BUILD"), "{listing}");
}

#[test]
fn optimizer_certify_records_each_certificate_in_run_json() {
    // Cartographer on the loop world closes loops and optimises its graph; with the
    // certifiable solver as the optimizer the result is certified, and run.json says so.
    // (`sdp_relaxation` certifies it too: `the_relaxation_certifies_the_loop_world`.)
    let r = cartographer_loop_run(&[
        "optimizer.plugin=riemannian_staircase",
        "optimizer.certify=true",
    ]);
    let certs = r["certificates"].as_array().expect("certificates");
    assert_eq!(certs.len() as u64, r["optimizations"].as_u64().unwrap());
    assert!(!certs.is_empty());
    for c in certs {
        assert!(c["nodes"].as_u64().unwrap() > 10, "{c}");
        assert_eq!(c["certified"], true, "{c}");
        let (f, gap) = (c["objective"].as_f64().unwrap(), c["gap"].as_f64().unwrap());
        assert!(f > 0.0 && gap.abs() <= 1e-6 * f, "{c}");
        assert!(
            c["lambda_min"].is_number() && c.get("fallback").is_none(),
            "{c}"
        );
    }
    let toml = r["pipeline_toml"].as_str().unwrap();
    assert!(toml.contains("certify = true"), "{toml}");
}

/// The relaxation on the loop world (odometry weights 1e5, F = 2.9e7): its rounding is the
/// certified optimum and is returned unpolished (a polish step made S indefinite: gap −1.4,
/// λmin −0.12 < −η = −0.10, refused).
#[cfg(feature = "sdp")]
#[test]
fn the_relaxation_certifies_the_loop_world() {
    let r = cartographer_loop_run(&["optimizer.plugin=sdp_relaxation", "optimizer.certify=true"]);
    let certs = r["certificates"].as_array().expect("certificates");
    assert!(!certs.is_empty());
    for c in certs {
        assert_eq!(c["certified"], true, "{c}");
        let f = c["objective"].as_f64().unwrap();
        assert!(
            f > 1e7 && c["gap"].as_f64().unwrap().abs() <= 1e-6 * f,
            "{c}"
        );
    }
}

#[test]
fn optimizer_fallback_replaces_an_uncertified_result_and_says_so() {
    // sparse_pose_adjustment minimises Cartographer's cost (angle residual), not the chordal
    // one the certificate is about: not certified; the certifiable solver's result is, and
    // replaces it.
    let r = cartographer_loop_run(&["optimizer.fallback=riemannian_staircase"]);
    let c = &r["certificates"][0];
    assert_eq!(c["local"]["certified"], false, "{c}");
    assert_eq!(c["fallback"]["plugin"], "riemannian_staircase", "{c}");
    assert_eq!(c["fallback"]["used"], true, "{c}");
    assert_eq!(c["certified"], true, "{c}");
    assert!(
        c["objective"].as_f64() <= c["local"]["objective"].as_f64(),
        "{c}"
    );
    // Bad host keys are located one-line errors.
    let e = run_err(
        slam()
            .arg("check")
            .arg(repo().join("pipelines/cartographer.toml"))
            .args(["--set", "optimizer.fallback=nonesuch"]),
    );
    assert!(
        e.contains("[optimizer] fallback: unknown optimizer plugin `nonesuch`; available:")
            && e.contains("riemannian_staircase"),
        "{e}"
    );
    let e = run_err(
        slam()
            .arg("check")
            .arg(repo().join("pipelines/cartographer.toml"))
            .args(["--set", "optimizer.certify=3"]),
    );
    assert!(e.contains("[optimizer] certify: expected boolean"), "{e}");
    let e = run_err(
        slam()
            .arg("check")
            .arg(repo().join("pipelines/cartographer.toml"))
            .args(["--set", "optimizer.certfy=true"]),
    );
    assert!(
        e.contains("unknown key `certfy`")
            && e.contains("valid keys: plugin, library, certify, fallback, "),
        "{e}"
    );
}

/// Relations are motions of the laser: `slam run` moves the base poses of its trajectory by
/// the input's laser offset (FR079: 0.04 m ahead of the base) before comparing, and `slam
/// eval` does the same from the `run.json` beside the trajectory, unless told otherwise.
/// The odometry pipeline on the first 600 scans of FR079, evaluated against its relations:
/// the output directory and run.json.
fn fr079_odometry_run(extra: &[&str]) -> (tempfile::TempDir, serde_json::Value) {
    let bag = slam_core::datasets::require_dataset("bags/benchmark/fr079.orig.bag");
    let rels = slam_core::datasets::require_dataset("relations/fr079.relations");
    let dir = tempfile::tempdir().unwrap();
    run_ok(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/odometry.toml"))
            .arg("--input")
            .arg(&bag)
            .arg("--relations")
            .arg(&rels)
            .args(extra)
            .args(["--max-scans", "600", "--quiet", "--out"])
            .arg(dir.path()),
    );
    let text = std::fs::read_to_string(dir.path().join("run.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    (dir, json)
}

#[test]
fn a_scan_delay_reads_the_odometry_earlier() {
    // FR079's laser stamps are late against its odometry by about 0.15 s (docs/evaluation.md):
    // read that much earlier, the odometry's rotations agree better with the relations.
    let rotation = |json: &serde_json::Value| {
        json["evaluation"]["relations_freiburg"]["rotation_abs"]["mean"]
            .as_f64()
            .unwrap()
    };
    let (_plain, plain) = fr079_odometry_run(&["--scan-delay", "0"]);
    let (_delayed, delayed) = fr079_odometry_run(&["--scan-delay", "0.15"]);
    let (a, b) = (rotation(&plain), rotation(&delayed));
    assert!(
        b < 0.8 * a,
        "rotation error {b} with the delay, {a} without"
    );
    let notes = delayed["input"]["notes"].to_string();
    assert!(notes.contains("scan delay 0.15 s"), "{notes}");
    // By default the delay is estimated from the log (0.14 s) and applied, and run.json says
    // what was estimated.
    let (_auto, auto) = fr079_odometry_run(&[]);
    let c = rotation(&auto);
    assert!(c < 0.8 * a, "rotation error {c} estimated, {a} without");
    let delay = common::detection(&auto["input"], "scan_delay");
    assert_eq!(delay["applied"], true, "{delay}");
    assert!(
        delay["evidence"]
            .as_str()
            .unwrap()
            .starts_with("estimated 0.14"),
        "{delay}"
    );
    let e = run_err(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/odometry.toml"))
            .args(["--scan-delay", "inf", "--quiet"]),
    );
    assert!(
        e.trim().lines().count() == 1 && e.contains("--scan-delay"),
        "{e}"
    );
}

#[test]
fn relations_are_evaluated_at_the_laser_the_input_declares() {
    let rels = slam_core::datasets::require_dataset("relations/fr079.relations");
    let (dir, json) = fr079_odometry_run(&[]);
    let f = &json["evaluation"]["relations_freiburg"];
    assert_eq!(
        f["options"]["sensor_offset"]["x"].as_f64(),
        Some(0.04),
        "{f}"
    );
    let stats = |v: &serde_json::Value| {
        let t = &v["translation_abs"];
        (t["mean"].as_f64().unwrap(), t["max"].as_f64().unwrap())
    };
    let in_run = stats(f);
    let eval = |extra: &[&str]| {
        let (out, _) = run_ok(
            eval_of(&dir.path().join("trajectory.tum"))
                .arg("--relations")
                .arg(&rels)
                .args(["--variant", "freiburg", "--json"])
                .args(extra),
        );
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        stats(&v["relations_freiburg"])
    };
    // trajectory.tum holds 9 decimals; the run evaluated the poses in memory.
    let same = |a: (f64, f64)| (a.0 - in_run.0).abs() < 1e-8 && (a.1 - in_run.1).abs() < 1e-8;
    assert!(same(eval(&[])), "{in_run:?}");
    assert!(same(eval(&["--laser-offset", "0.04,0,0"])), "{in_run:?}");
    // At the base, the relation with the largest error (a turn) is 2 mm off.
    let at_base = eval(&["--laser-offset", "0,0,0"]);
    assert!(
        (at_base.1 - in_run.1).abs() > 1e-3,
        "{at_base:?} {in_run:?}"
    );
    let e = run_err(
        eval_of(&dir.path().join("trajectory.tum"))
            .arg("--relations")
            .arg(&rels)
            .args(["--laser-offset", "0.04,nan,0"]),
    );
    assert!(e.contains("X,Y,THETA"), "{e}");
    // `slam run --laser-offset` declares the mounting instead of the input; the note and the
    // relations evaluation follow it.
    let (_declared, json) = fr079_odometry_run(&["--laser-offset", "0.1,0,0"]);
    assert_eq!(json["input"]["laser_offset"]["x"].as_f64(), Some(0.1));
    let notes = json["input"]["notes"].to_string();
    assert!(
        notes.contains("from --laser-offset; the input declared (0.04, 0, 0 rad)"),
        "{notes}"
    );
    let f = &json["evaluation"]["relations_freiburg"]["options"]["sensor_offset"];
    assert_eq!(f["x"].as_f64(), Some(0.1), "{f}");
}

/// `slam run` of the odometry pipeline on 20 s (200 scans) of the simulated office with
/// `extra` arguments. (A simulator config rather than `--max-scans`: faults act on the log
/// as recorded, before it is sliced.)
fn faulty_sim_run(dir: &Path, extra: &[&std::ffi::OsStr]) -> serde_json::Value {
    let cfg = dir.with_extension("sim.toml");
    std::fs::write(&cfg, "world = \"office\"\nduration_s = 20\n").unwrap();
    let mut cmd = slam();
    cmd.arg("run")
        .arg(repo().join("pipelines/odometry.toml"))
        .arg("--input")
        .arg(format!("sim:{}", cfg.display()))
        .args(["--seed", "3", "-q"])
        .args(extra);
    run_ok(cmd.arg("--out").arg(dir));
    run_json(dir)
}

#[test]
fn faults_are_injected_into_the_input_and_noted_in_run_json() {
    let tmp = tempfile::tempdir().unwrap();
    let faults = tmp.path().join("faults.toml");
    std::fs::write(
        &faults,
        "[[fault]]\nkind = \"scan_decimation\"\nkeep_every = 4\n[[fault]]\nkind = \"odometry_stall\"\nat = 5\nduration = 1\n",
    )
    .unwrap();
    let (clean_dir, faulty_dir) = (tmp.path().join("clean"), tmp.path().join("faulty"));
    let clean = faulty_sim_run(&clean_dir, &[]);
    let faulty = faulty_sim_run(&faulty_dir, &["--faults".as_ref(), faults.as_os_str()]);
    let notes: Vec<&str> = faulty["input"]["notes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    let noted = |what: &str| {
        notes
            .iter()
            .any(|n| n.contains("faults.toml") && n.contains(what))
    };
    assert!(
        noted("scan_decimation: every 4th scan kept over the whole log: 50 of 200 scans left"),
        "{notes:?}"
    );
    assert!(
        noted("odometry_stall: odometry stalls at t = 5.0 s, 1 s each"),
        "{notes:?}"
    );
    assert_eq!(
        (clean["scans"].as_u64(), faulty["scans"].as_u64()),
        (Some(200), Some(50))
    );
    // The ground truth is the simulator's, untouched (up to the last scan left); the 50
    // poses left are evaluated against it, and the stall makes the odometry pipeline worse.
    let gt = |d: &Path| std::fs::read_to_string(d.join("ground_truth.tum")).unwrap();
    assert!(
        gt(&clean_dir).starts_with(&gt(&faulty_dir)),
        "ground truth changed"
    );
    assert!(lines(&faulty_dir.join("ground_truth.tum")) > 190);
    assert_eq!(lines(&faulty_dir.join("trajectory.tum")), 50);
    let ate = |j: &serde_json::Value| {
        j["evaluation"]["ate"]["translation"]["rmse"]
            .as_f64()
            .unwrap()
    };
    assert!(
        ate(&faulty) > ate(&clean),
        "{} {}",
        ate(&faulty),
        ate(&clean)
    );
    // A bad fault file is a one-line error naming it and the key.
    std::fs::write(
        &faults,
        "[[fault]]\nkind = \"odometry_stall\"\nkeep_every = 2\n",
    )
    .unwrap();
    let e = run_err(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/odometry.toml"))
            .args(["--input", "sim", "--max-scans", "20", "-q", "--faults"])
            .arg(&faults)
            .arg("--out")
            .arg(tmp.path().join("bad")),
    );
    assert!(
        e.contains("faults.toml:3:")
            && e.contains("`keep_every` does not apply to odometry_stall")
            && e.trim().lines().count() == 1,
        "{e}"
    );
}

/// `--ground-truth recorded` scores a run against the robot poses a CARMEN log's laser lines
/// record, and refuses an input that records none.
#[test]
fn recorded_poses_are_a_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("corrected.log");
    let mut text = String::new();
    for i in 0..40 {
        let (x, y, t) = (0.1 * i as f64, 0.02 * i as f64, 0.01 * i as f64);
        // Robot pose and odometry alike: the odometry pipeline reproduces the recorded poses.
        text += &format!("FLASER 3 1 2 3 {x} {y} {t} {x} {y} {t} {}.0 h 0\n", i + 1);
    }
    std::fs::write(&log, text).unwrap();
    let out = dir.path().join("o");
    run_ok(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/odometry.toml"))
            .arg("--input")
            .arg(&log)
            .arg("--out")
            .arg(&out)
            .arg("--ground-truth")
            .arg("recorded")
            .arg("--quiet"),
    );
    let json = run_json(&out);
    let ate = json["evaluation"]["ate"]["translation"]["rmse"]
        .as_f64()
        .expect("ATE in run.json");
    assert!(
        ate < 1e-6,
        "odometry equal to the recorded poses: ATE {ate}"
    );
    assert_eq!(lines(&out.join("ground_truth.tum")), 40);
    let e = run_err(
        slam()
            .arg("run")
            .arg(repo().join("pipelines/odometry.toml"))
            .arg("--input")
            .arg("sim")
            .arg("--max-scans")
            .arg("5")
            .arg("--out")
            .arg(dir.path().join("sim"))
            .arg("--ground-truth")
            .arg("recorded"),
    );
    assert!(e.contains("records no robot poses"), "{e}");
    assert_eq!(e.trim_end().lines().count(), 1, "{e}");
}
