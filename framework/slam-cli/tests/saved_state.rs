//! Saved states end to end: `slam run --save-state`, `--continue`, and `pose_graph.g2o`.

use std::path::{Path, PathBuf};
use std::process::Command;

use slam_core::Pose2;
use slam_core::grid::{GridState, rasterize};
use slam_core::stages::CellLayout;

mod common;
use common::{repo, run_json, slam, slam_run, tum_poses};

fn ok(cmd: &mut Command) -> String {
    let out = cmd.output().expect("slam runs");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "slam failed:\n{err}");
    err
}

fn fails(cmd: &mut Command) -> String {
    let out = cmd.output().expect("slam runs");
    assert!(!out.status.success(), "slam should have failed");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The map store the pipeline builds, initialised as a run initialises it.
fn fresh_store(pipeline: &str) -> (slam_engine::Stages, CellLayout) {
    let search = slam_host::SearchPath::standard(&[]);
    let (p, registry) =
        slam_host::load_pipeline(&repo().join(pipeline), &[], &search, false).unwrap();
    let mut stages = slam_host::build_stages(&p, &registry, 1).unwrap();
    let layout = stages.check_compatibility().unwrap();
    stages.map_store.init(&layout, &Pose2::IDENTITY).unwrap();
    (stages, layout)
}

/// Per store: the state's output grid is the run's map.pgm byte for byte; a fresh store given
/// the state composes that same grid, and saves the very bytes it was given.
#[test]
fn each_store_round_trips_its_state_byte_for_byte() {
    for (pipeline, scans) in [
        ("pipelines/tinyslam.toml", "120"),
        ("pipelines/gmapping.toml", "60"),
        ("pipelines/cartographer.toml", "200"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("run.state");
        ok(&mut slam_run(
            pipeline,
            "sim:office",
            &dir.path().join("out"),
            &["--max-scans", scans, "--save-state", file.to_str().unwrap()],
        ));
        let state = slam_state::read(&file).unwrap();
        assert!(!state.trajectory.is_empty(), "{pipeline}");

        // The saved output grid, rasterised and written as a run writes its map.
        let (mut stages, layout) = fresh_store(pipeline);
        let grid = state.grid().unwrap();
        let raster = rasterize(&grid.view(), |c| c == layout.defaults.as_slice()).unwrap();
        let img = slam_io::OccupancyImage::from(raster);
        slam_io::write_map_server(dir.path(), "again", &img).unwrap();
        assert_eq!(
            std::fs::read(dir.path().join("again.pgm")).unwrap(),
            std::fs::read(dir.path().join("out/map.pgm")).unwrap(),
            "{pipeline}: saved grid vs map.pgm"
        );

        let store = &mut stages.map_store;
        store.load_state(&state.store).unwrap();
        let best = store.best();
        assert_eq!(
            GridState::of_view(&store.output_grid(best)),
            state.output_grid,
            "{pipeline}: loaded store's map"
        );
        assert_eq!(
            store.save_state().unwrap(),
            state.store,
            "{pipeline}: save(load(save))"
        );
        // The loaded store is where the saved run ended.
        let last = state.trajectory.last().unwrap().pose;
        let at = store.map_pose(best);
        assert!(
            (at.x - last.x).hypot(at.y - last.y) < 1e-9,
            "{pipeline}: {at:?} vs {last:?}"
        );
    }
}

fn saved(dir: &Path) -> PathBuf {
    let file = dir.join("tiny.state");
    ok(&mut slam_run(
        "pipelines/tinyslam.toml",
        "sim:office",
        &dir.join("first"),
        &["--max-scans", "40", "--save-state", file.to_str().unwrap()],
    ));
    file
}

#[test]
fn another_version_family_or_a_cut_file_is_refused_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let file = saved(dir.path());
    let bytes = std::fs::read(&file).unwrap();
    let try_continue = |pipeline: &str, path: &Path| {
        fails(&mut slam_run(
            pipeline,
            "sim:office",
            &dir.path().join("next"),
            &["--max-scans", "10", "--continue", path.to_str().unwrap()],
        ))
    };
    // A previous format version's header.
    let mut old = bytes.clone();
    old[8..12].copy_from_slice(&(slam_state::FORMAT_VERSION - 1).to_le_bytes());
    let path = dir.path().join("old.state");
    std::fs::write(&path, &old).unwrap();
    let e = try_continue("pipelines/tinyslam.toml", &path);
    assert!(
        e.contains("old.state") && e.contains("format version 0") && e.trim().lines().count() == 1,
        "{e}"
    );
    // Cut in the middle.
    let path = dir.path().join("cut.state");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = try_continue("pipelines/tinyslam.toml", &path);
    assert!(
        e.contains("truncated") && e.trim().lines().count() == 1,
        "{e}"
    );
    // Another family: the submap graph cannot continue a single grid.
    let e = try_continue("pipelines/cartographer.toml", &file);
    assert!(
        e.contains("`single`") && e.contains("`submap_graph`") && e.trim().lines().count() == 1,
        "{e}"
    );
}

/// The exported graph is what `slam optimize` reads: its nodes and edges are the store's.
#[test]
fn slam_optimize_reads_the_exported_pose_graph() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("carto");
    ok(&mut slam_run(
        "pipelines/cartographer.toml",
        "sim:office",
        &out,
        &["--max-scans", "150"],
    ));
    let g2o = out.join("pose_graph.g2o");
    let text = std::fs::read_to_string(&g2o).unwrap();
    let vertices = text.lines().filter(|l| l.starts_with("VERTEX_SE2")).count();
    let edges = text.lines().filter(|l| l.starts_with("EDGE_SE2")).count();
    assert!(vertices > 10 && edges >= vertices - 1, "{vertices} {edges}");
    let report = slam()
        .arg("optimize")
        .arg(&g2o)
        .args(["--optimizer", "sparse_pose_adjustment", "--json"])
        .output()
        .unwrap();
    assert!(
        report.status.success(),
        "{}",
        String::from_utf8_lossy(&report.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&report.stdout).unwrap();
    assert_eq!(json["nodes"].as_u64(), Some(vertices as u64), "{json}");
    assert_eq!(json["edges"].as_u64(), Some(edges as u64), "{json}");
    let (f0, f) = (
        json["F_initial"].as_f64().unwrap(),
        json["F"].as_f64().unwrap(),
    );
    assert!(f.is_finite() && f <= f0, "{f0} -> {f}");
}

/// ACES 0..60 s mapped and saved, then continued with 60..120 s: the continued run starts
/// where the first ended and keeps the relations error of its slice small, for the submap
/// graph and the single grid.
#[test]
fn continued_mapping_on_aces_starts_where_the_first_half_ended() {
    let bag = slam_core::datasets::require_dataset("bags/benchmark/aces.orig.bag");
    let rels = slam_core::datasets::require_dataset("relations/aces.relations");
    for (pipeline, bound) in [
        ("pipelines/cartographer.toml", 0.1),
        ("pipelines/tinyslam.toml", 0.2),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("first.state");
        let input = bag.to_str().unwrap();
        ok(&mut slam_run(
            pipeline,
            input,
            &dir.path().join("first"),
            &[
                "--time-window",
                "0..60",
                "--save-state",
                file.to_str().unwrap(),
            ],
        ));
        let second = dir.path().join("second");
        ok(&mut slam_run(
            pipeline,
            input,
            &second,
            &[
                "--time-window",
                "60..120",
                "--continue",
                file.to_str().unwrap(),
                "--relations",
                rels.to_str().unwrap(),
                "--save-state",
                dir.path().join("union.state").to_str().unwrap(),
            ],
        ));
        let first = tum_poses(&dir.path().join("first/trajectory.tum"));
        let next = tum_poses(&second.join("trajectory.tum"));
        let (end, start) = (first.last().unwrap().1, next[0].1);
        // A scan apart at ACES's speeds (under 1 m/s, 5 Hz or faster).
        assert!(
            (end.x - start.x).hypot(end.y - start.y) < 0.5,
            "{pipeline}: {end:?} -> {start:?}"
        );
        let json = run_json(&second);
        let r = &json["evaluation"]["relations_freiburg"];
        let mean = r["translation_abs"]["mean"].as_f64().unwrap();
        assert!(r["n_used"].as_u64().unwrap() > 20, "{pipeline}: {r}");
        assert!(mean < bound, "{pipeline}: relations error {mean} m");
        // The union is saved again and reads back.
        let union = slam_state::read(&dir.path().join("union.state")).unwrap();
        assert_eq!(
            union.header.pipeline_hash,
            slam_state::read(&file).unwrap().header.pipeline_hash
        );
    }
}

/// A state that cannot be written fails the run with the path in the message, and the run's
/// trajectory and map are written all the same: the outputs are never lost to it.
#[test]
fn a_state_that_cannot_be_written_fails_the_run_after_its_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let blocked = dir.path().join("a-file");
    std::fs::write(&blocked, b"not a directory").unwrap();
    let state = blocked.join("run.state");
    let err = fails(&mut slam_run(
        "pipelines/gmapping.toml",
        "sim:office",
        &out,
        &["--max-scans", "60", "--save-state", state.to_str().unwrap()],
    ));
    assert!(
        err.contains("--save-state") && err.contains(&*state.to_string_lossy()),
        "{err}"
    );
    for file in ["trajectory.tum", "map.pgm", "map.yaml"] {
        assert!(out.join(file).is_file(), "{file} missing; stderr:\n{err}");
    }
    assert_eq!(tum_poses(&out.join("trajectory.tum")).len(), 60);
}
