//! `slam optimize` end to end on a small benchmark graph.

use slam_core::datasets::require_dataset;

mod common;
use common::slam;

/// The `--json` report of `slam optimize GRAPH ARGS…`, which must succeed.
fn optimize_json(graph: &std::path::Path, args: &[&str]) -> serde_json::Value {
    let out = slam()
        .arg("optimize")
        .arg(graph)
        .args(args)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn optimize_reads_toro_writes_g2o_and_reports_a_certified_optimum() {
    let graph = require_dataset("posegraphs/carlone/CSAIL_P_toro.graph");
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("csail.g2o");
    let report = optimize_json(
        &graph,
        &[
            "--optimizer",
            "sparse_pose_adjustment",
            "--out",
            out_path.to_str().unwrap(),
        ],
    );
    let f = report["F"].as_f64().unwrap();
    // SE-Sync Table 1: 3.170e1 (31.7037 recomputed, certified).
    assert!((f - 31.7037).abs() / 31.7037 < 1e-4, "F = {f}");
    assert_eq!(report["certificate"]["certified"], true, "{report}");
    assert_eq!(report["nodes"], 1045);
    // The written graph has the optimised poses: its F is the reported one.
    let written = std::fs::read_to_string(&out_path).unwrap();
    let file = slam_posegraph::io::parse_graph(&written).unwrap();
    assert!(file.has_vertices);
    let again = slam_posegraph::sesync::objective(&file.graph.poses, &file.graph.edges).unwrap();
    assert!((again - f).abs() < 1e-6 * f, "{again} vs {f}");
    let chi2 = slam_posegraph::sesync::chi2(&file.graph.poses, &file.graph.edges).unwrap();
    assert!((chi2 - report["chi2"].as_f64().unwrap()).abs() < 1e-6 * chi2);
}

#[test]
fn optimize_errors_are_one_line() {
    let graph = require_dataset("posegraphs/gtsam/pose2example.txt");
    for args in [
        vec!["--optimizer", "no_such_optimizer"],
        vec!["--set", "no_such_param=1"],
        vec!["--set", "max_iterations=-3"],
        vec!["--init", "magic"],
        vec!["--kernel", "tukey"],
        vec!["--kernel", "cauchy:-1"],
        vec!["--kernel-edges", "some"],
        vec!["--kernel", "gm:0"],
        vec!["--kernel", "walls=huber"],
        vec!["--kernel", "odometry=huber", "--kernel", "odometry=cauchy"],
        vec!["--kernel", "gnc", "--kernel", "odometry=gnc-gm"],
        vec!["--kernel-edges", "all", "--kernel", "odometry=huber"],
        vec!["--inject-outliers", "1.5"],
    ] {
        let out = slam()
            .arg("optimize")
            .arg(&graph)
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    }
    let ok = slam().arg("optimize").arg(&graph).output().unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
}

/// Issue 27 end to end: CSAIL with 5 % wrong closures (59, seed 1); least squares is metres
/// off the clean optimum, GNC from odometry is on it and reports its decisions, the
/// certificate is of the inlier subgraph, and an uncertified result says why.
#[test]
fn optimize_with_gnc_survives_wrong_closures_and_reports_why_a_result_is_refused() {
    let graph = require_dataset("posegraphs/se-sync/CSAIL.g2o");
    let common = [
        "--init",
        "odometry",
        "--inject-outliers",
        "0.05",
        "--seed",
        "1",
    ];
    let ls = optimize_json(&graph, &common);
    assert_eq!(ls["outliers"]["added"], 59, "{ls}");
    assert!(
        ls["outliers"]["rms_position_error_m"].as_f64().unwrap() > 1.0,
        "{ls}"
    );
    assert_eq!(ls["certificate"]["certified"], false, "{ls}");
    assert!(
        ls["certificate"]["reason"]
            .as_str()
            .unwrap()
            .contains("negative"),
        "{ls}"
    );
    let mut args = common.to_vec();
    args.extend(["--kernel", "gnc"]);
    let gnc = optimize_json(&graph, &args);
    assert!(
        gnc["outliers"]["rms_position_error_m"].as_f64().unwrap() < 0.3,
        "{gnc}"
    );
    assert_eq!(gnc["outliers"]["decisions"]["outlier_recall"], 1.0, "{gnc}");
    assert_eq!(gnc["certificate"]["certified"], true, "{gnc}");
    assert!(
        gnc["certificate_scope"]
            .as_str()
            .unwrap()
            .contains("inlier subgraph"),
        "{gnc}"
    );
    let mut args = common.to_vec();
    args.extend(["--kernel", "cauchy:0.3"]);
    let cauchy = optimize_json(&graph, &args);
    assert!(cauchy["certificate"].is_null(), "{cauchy}");
    // Kernels per edge class, reported per class: Geman–McClure on the closures with Huber
    // on the odometry is on the clean optimum and down-weights the wrong closures.
    let mut args = common.to_vec();
    args.extend([
        "--kernel",
        "loop-closure=gm:1",
        "--kernel",
        "odometry=huber:3",
    ]);
    let gm = optimize_json(&graph, &args);
    assert!(
        gm["outliers"]["rms_position_error_m"].as_f64().unwrap() < 0.1,
        "{gm}"
    );
    assert_eq!(gm["kernel"], "odometry=huber:3, loop-closure=gm:1", "{gm}");
    let classes = &gm["classes"];
    assert_eq!(classes["odometry"]["kernel"], "huber:3", "{gm}");
    assert_eq!(classes["odometry"]["edges"], 1044, "{gm}");
    assert_eq!(classes["odometry"]["down_weighted"], 0, "{gm}");
    assert_eq!(classes["loop-closure"]["edges"], 128 + 59, "{gm}");
    assert!(
        classes["loop-closure"]["down_weighted"].as_u64().unwrap() >= 59,
        "{gm}"
    );
    assert!(gm["certificate"].is_null(), "{gm}");
}

#[cfg(feature = "sdp")]
#[test]
fn optimize_with_the_relaxation_reaches_the_local_optimum_and_refuses_big_graphs() {
    let graph = require_dataset("posegraphs/gtsam/pose2example.txt");
    let local = optimize_json(&graph, &["--optimizer", "sparse_pose_adjustment"]);
    let sdp = optimize_json(&graph, &["--optimizer", "sdp_relaxation"]);
    let (fl, fs) = (local["F"].as_f64().unwrap(), sdp["F"].as_f64().unwrap());
    assert!((fl - fs).abs() <= 1e-6 * fl.max(1.0), "{fl} vs {fs}");
    assert_eq!(sdp["certificate"]["certified"], true, "{sdp}");
    let out = slam()
        .arg("optimize")
        .arg(&graph)
        .args(["--optimizer", "sdp_relaxation", "--set", "max_nodes=3"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        // One line of refusal (gtsam's file has no final newline, which is warned about).
        err.contains("above max_nodes = 3")
            && err
                .trim()
                .lines()
                .filter(|l| !l.starts_with("warning:"))
                .count()
                == 1,
        "{err}"
    );
}

/// Runs `slam optimize ARGS…` to its end, killing it after `limit` (a hang is a failure):
/// (succeeded, stderr).
fn optimize_within(args: &[&std::ffi::OsStr], limit: std::time::Duration) -> (bool, String) {
    use std::io::Read;
    let mut child = slam()
        .arg("optimize")
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let status = common::wait_or_fail(&mut child, limit, &("slam optimize", args));
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    (status.success(), err)
}

#[test]
fn optimize_refuses_hostile_graphs_at_once_naming_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let v = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\n\
             EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n";
    for (name, last, what) in [
        // One edge measuring 1e300 m: the certificate's shift loop never ended; without it
        // the optimiser wrote a vertex at 5.8e297.
        ("huge.g2o", "EDGE_SE2 1 2 1e300 0 0 1 0 0 1 0 1", "beyond"),
        (
            "indefinite.g2o",
            "EDGE_SE2 1 2 1 0 0 1 0 0 -1 0 1",
            "not positive definite",
        ),
        (
            "undefined.g2o",
            "EDGE_SE2 1 9 1 0 0 1 0 0 1 0 1",
            "does not define",
        ),
        ("cut.g2o", "EDGE_SE2 1 2 1 0 0 1 0 0 1", "expected 11"),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, format!("{v}{last}\n")).unwrap();
        for extra in [&[][..], &["--no-certify"][..]] {
            let mut args = vec![path.as_os_str()];
            args.extend(extra.iter().map(std::ffi::OsStr::new));
            let (ok, err) = optimize_within(&args, std::time::Duration::from_secs(60));
            assert!(!ok, "{name} {extra:?} accepted");
            assert_eq!(err.trim().lines().count(), 1, "{name}: {err}");
            let at = format!("{}:5: ", path.display());
            assert!(err.contains(&at) && err.contains(what), "{name}: {err}");
        }
    }
    // --init file on a graph without vertex lines says what is missing.
    let path = dir.path().join("edges_only.g2o");
    std::fs::write(
        &path,
        "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 1 2 1 0 0 1 0 0 1 0 1\n",
    )
    .unwrap();
    let args = [path.as_os_str(), "--init".as_ref(), "file".as_ref()];
    let (ok, err) = optimize_within(&args, std::time::Duration::from_secs(60));
    assert!(!ok && err.contains("no VERTEX lines"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

#[test]
fn optimize_out_does_not_overwrite_its_input_without_force() {
    let source = require_dataset("posegraphs/gtsam/pose2example.txt");
    let dir = tempfile::tempdir().unwrap();
    let graph = dir.path().join("graph.g2o");
    std::fs::copy(&source, &graph).unwrap();
    let before = std::fs::read(&graph).unwrap();
    std::fs::create_dir(dir.path().join("sub")).unwrap();
    // The same file, spelled directly and through another path.
    let other_spelling = dir.path().join("sub/../graph.g2o");
    for out in [&graph, &other_spelling] {
        let (ok, err) = optimize_within(
            &[graph.as_os_str(), "--out".as_ref(), out.as_os_str()],
            std::time::Duration::from_secs(60),
        );
        assert!(!ok, "--out {} accepted", out.display());
        assert!(
            err.contains("--force") && err.trim().lines().count() == 1,
            "{err}"
        );
        assert_eq!(
            std::fs::read(&graph).unwrap(),
            before,
            "the input was changed"
        );
    }
    let (ok, err) = optimize_within(
        &[
            graph.as_os_str(),
            "--out".as_ref(),
            graph.as_os_str(),
            "--force".as_ref(),
        ],
        std::time::Duration::from_secs(60),
    );
    assert!(ok, "{err}");
    let after = std::fs::read_to_string(&graph).unwrap();
    assert_ne!(
        after.as_bytes(),
        &before[..],
        "--force writes the optimised graph"
    );
    assert!(
        slam_posegraph::io::parse_graph(&after)
            .unwrap()
            .has_vertices
    );
}
