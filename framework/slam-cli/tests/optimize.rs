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
        err.contains("above max_nodes = 3") && err.trim().lines().count() == 1,
        "{err}"
    );
}
