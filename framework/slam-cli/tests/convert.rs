//! `slam convert`: a converted log gives the same run as its source (trajectory byte for byte,
//! the same input detections), a converted file converts to itself byte for byte, and bad
//! paths are refused in one line.

use std::path::Path;

mod common;
use common::{detection, run, run_json, run_ok, slam, slam_run};

fn convert(input: &Path, output: &Path, extra: &[&str]) -> String {
    run_ok(slam().arg("convert").arg(input).arg(output).args(extra))
}

/// tinySLAM on the first `scans` scans of `input`: (trajectory.tum bytes, run.json's input
/// section without its source and spec, which name the file).
fn tinyslam(input: &Path, scans: usize) -> (Vec<u8>, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    let n = scans.to_string();
    run_ok(&mut slam_run(
        "pipelines/tinyslam.toml",
        input.to_str().unwrap(),
        dir.path(),
        &["--max-scans", &n],
    ));
    let tum = std::fs::read(dir.path().join("trajectory.tum")).unwrap();
    let mut input = run_json(dir.path())["input"].clone();
    let obj = input.as_object_mut().unwrap();
    obj.remove("source");
    obj.remove("spec");
    (tum, input)
}

/// Converts `source` into `mcap` with `extra` options and runs tinySLAM on the first `scans`
/// scans of both: the same trajectory and the same detections, notes, scan and odometry
/// counts and laser offset. Returns what convert printed, the trajectory's bytes and the
/// input section.
fn same_run(
    source: &Path,
    mcap: &Path,
    scans: usize,
    extra: &[&str],
) -> (String, Vec<u8>, serde_json::Value) {
    let printed = convert(source, mcap, extra);
    let (tum_a, input_a) = tinyslam(source, scans);
    let (tum_b, input_b) = tinyslam(mcap, scans);
    assert!(tum_a == tum_b, "trajectories differ");
    assert_eq!(input_a, input_b);
    (printed, tum_a, input_a)
}

/// [`same_run`], and converting the conversion gives the same bytes.
fn same_run_and_round_trip(source: &Path, scans: usize) {
    let dir = tempfile::tempdir().unwrap();
    let once = dir.path().join("once.mcap");
    let twice = dir.path().join("twice.mcap");
    let (out, tum, input) = same_run(source, &once, scans, &[]);
    assert!(out.contains("/scan [sensor_msgs/msg/LaserScan]"), "{out}");
    convert(&once, &twice, &[]);
    assert!(
        std::fs::read(&once).unwrap() == std::fs::read(&twice).unwrap(),
        "a converted file does not convert to itself"
    );
    assert!(tum.len() > 100 * scans / 2, "a real trajectory");
    let detections = input["detections"].to_string();
    // The ROS1 bag's acquisition order is known (header.seq): the conversion must carry it.
    assert!(!detections.contains("unknown"), "{detections}");
}

#[test]
fn the_aces_bag_and_its_conversion_give_the_same_run() {
    let bag = slam_core::datasets::require_dataset("bags/benchmark/aces.orig.bag");
    same_run_and_round_trip(&bag, 300);
}

#[test]
fn fr079_and_its_conversion_find_the_same_quirks() {
    // FR079's odometry loses the direction of travel and its scans are late: the detections
    // that find both read the whole log, so a short run checks them.
    let bag = slam_core::datasets::require_dataset("bags/benchmark/fr079.orig.bag");
    let dir = tempfile::tempdir().unwrap();
    let (_, _, input) = same_run(
        &bag,
        &dir.path().join("fr079.mcap"),
        100,
        &["--compression", "lz4"],
    );
    let twist = detection(&input, "odometry_direction_from_twist");
    assert_eq!(twist["applied"], true, "{twist}");
}

#[test]
fn an_mcap_from_another_writer_converts_to_the_same_run() {
    // rosbags' MCAP of ACES (no header.seq: the recording order is unknown in both).
    let bag = slam_core::datasets::require_dataset("bags/derived/aces_ros2/aces_ros2.mcap");
    let dir = tempfile::tempdir().unwrap();
    same_run(
        &bag,
        &dir.path().join("aces.mcap"),
        200,
        &["--compression", "none"],
    );
}

#[test]
fn bad_paths_are_refused_in_one_line_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let bag = slam_core::datasets::require_dataset("bags/benchmark/aces.orig.bag");
    let copy = dir.path().join("aces.bag");
    std::fs::copy(&bag, &copy).unwrap();
    let one_line = |args: &[&Path], what: &str, file: &Path| {
        let (ok, text) = run(slam().arg("convert").args(args));
        assert!(!ok, "{args:?} succeeded");
        assert_eq!(text.trim().lines().count(), 1, "{text}");
        assert!(
            text.contains(what) && text.contains(&file.display().to_string()),
            "{text}"
        );
    };
    // An MCAP converted onto itself.
    let mcap = dir.path().join("aces.mcap");
    convert(&copy, &mcap, &[]);
    let before = std::fs::read(&mcap).unwrap();
    one_line(&[&mcap, &mcap], "refusing to overwrite", &mcap);
    // Also through another spelling of the same path.
    let other = dir.path().join(".").join("aces.mcap");
    one_line(&[&mcap, &other], "refusing to overwrite", &other);
    assert!(
        std::fs::read(&mcap).unwrap() == before,
        "the input is intact"
    );
    // Not an .mcap output, an output in a missing directory, a missing input.
    let txt = dir.path().join("aces.txt");
    one_line(&[&copy, &txt], "must be an .mcap file", &txt);
    let nowhere = dir.path().join("no/such/dir/out.mcap");
    one_line(&[&copy, &nowhere], "out.mcap", &nowhere);
    let missing = dir.path().join("missing.bag");
    one_line(&[&missing, &mcap], "missing.bag", &missing);
    // Not a log: the reader's own error.
    let junk = dir.path().join("junk.bag");
    std::fs::write(&junk, b"#ROSBAG V2.0\nnot a record").unwrap();
    one_line(&[&junk, &mcap], "junk.bag", &junk);
    // A CARMEN log: not converted (yet), said so.
    let carmen = dir.path().join("fixture.log");
    std::fs::write(&carmen, "FLASER 2 1.0 2.0 0 0 0 0 0 0 1.0 h 1.0\n").unwrap();
    one_line(&[&carmen, &mcap], "CARMEN log cannot be converted", &carmen);
    assert!(
        std::fs::read(&mcap).unwrap() == before,
        "the output is untouched"
    );
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 4, "no temporary file left: {left:?}");
}
