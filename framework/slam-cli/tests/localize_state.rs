//! `slam localize --state`: localization in a saved state (docs/localization.md). AMCL on a
//! grid state's map, read exactly as its map_server export; Cartographer's pure localization
//! in a submap-graph state, on the simulator and on a bounded slice of a real log.

use std::path::{Path, PathBuf};
use std::process::Command;

use slam_core::Pose2;

mod common;
use common::{repo, run, run_json, run_ok, slam, slam_run, tum_poses};

fn localize(input: &str, out: &Path, extra: &[&str]) -> Command {
    let mut cmd = slam();
    cmd.current_dir(repo())
        .arg("localize")
        .args(extra)
        .args(["--input", input, "--seed", "1", "--quiet", "--out"])
        .arg(out);
    cmd
}

fn pose_arg(p: &Pose2) -> String {
    format!("{},{},{}", p.x, p.y, p.theta)
}

/// Distances from each pose of `a` to the pose of `b` at the same stamp (stamps `b` lacks
/// are skipped), and how many were compared.
fn distances(a: &[(f64, Pose2)], b: &[(f64, Pose2)]) -> Vec<f64> {
    a.iter()
        .filter_map(|(t, p)| {
            b.iter()
                .find(|(u, _)| (u - t).abs() < 1e-6)
                .map(|(_, q)| (p.x - q.x).hypot(p.y - q.y))
        })
        .collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// A grid state (tinySLAM's `single` store) feeds AMCL as its exported map does: the same
/// trajectory to the bit from `--state` as from `--map` of the run's scale-mode export, and
/// that trajectory follows the mapping run's.
#[test]
fn amcl_on_a_grid_state_localizes_as_on_its_exported_map() {
    let dir = tempfile::tempdir().unwrap();
    let (a, state) = (dir.path().join("map"), dir.path().join("tiny.state"));
    run_ok(&mut slam_run(
        "pipelines/tinyslam.toml",
        "sim:office",
        &a,
        &[
            "--max-scans",
            "400",
            "--map-modes",
            "scale",
            "--save-state",
            state.to_str().unwrap(),
        ],
    ));
    let mapped = tum_poses(&a.join("trajectory.tum"));
    let start = pose_arg(&mapped[0].1);
    let (b, c) = (dir.path().join("state"), dir.path().join("export"));
    let common = ["--initial-pose", start.as_str(), "--max-scans", "400"];
    let mut from_state = vec!["--state", state.to_str().unwrap()];
    from_state.extend(common);
    run_ok(&mut localize("sim:office", &b, &from_state));
    let yaml = a.join("map_scale.yaml");
    let mut from_map = vec!["--map", yaml.to_str().unwrap()];
    from_map.extend(common);
    run_ok(&mut localize("sim:office", &c, &from_map));
    assert_eq!(
        run_json(&b)["pipeline_name"],
        "AMCL",
        "a grid state picks AMCL"
    );
    let (tb, tc) = (
        std::fs::read(b.join("trajectory.tum")).unwrap(),
        std::fs::read(c.join("trajectory.tum")).unwrap(),
    );
    assert!(
        tb == tc,
        "--state and --map of its export localize differently"
    );
    let d = distances(&tum_poses(&b.join("trajectory.tum")), &mapped);
    assert!(d.len() >= 390, "{} poses compared", d.len());
    assert!(mean(&d) < 0.15, "AMCL {} m from the mapping run", mean(&d));
}

/// What a state localization refuses, in one line naming the file: a file of another
/// format version, a grid state given to the Cartographer localization pipeline, `last`
/// without a state, and options that would change a map.
#[test]
fn localize_refuses_what_it_cannot_use() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("tiny.state");
    run_ok(&mut slam_run(
        "pipelines/tinyslam.toml",
        "sim:office",
        &dir.path().join("m"),
        &["--max-scans", "60", "--save-state", state.to_str().unwrap()],
    ));
    let mut bytes = std::fs::read(&state).unwrap();
    bytes[8] = 7; // the format version
    let other = dir.path().join("other.state");
    std::fs::write(&other, bytes).unwrap();
    let out = dir.path().join("o");
    let map = dir.path().join("m/map.yaml");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["--state", other.to_str().unwrap()],
            "format version 7; this build reads version 1",
        ),
        (
            vec![
                "--state",
                state.to_str().unwrap(),
                "--pipeline",
                "pipelines/localize-cartographer.toml",
            ],
            "saved by map store `single` (pipeline `tinySLAM`), which map store `submap_graph` cannot continue",
        ),
        (
            vec!["--map", map.to_str().unwrap(), "--initial-pose", "last"],
            "--initial-pose last takes the last pose of a --state",
        ),
        (
            vec!["--state", state.to_str().unwrap(), "--save-state", "x"],
            "--save-state does not apply",
        ),
    ];
    for (args, expected) in cases {
        let (ok, text) = run(&mut localize("sim:office", &out, &args));
        assert!(!ok, "{args:?} succeeded");
        assert!(text.contains(expected), "{args:?}: {text}");
        let lines = text.lines().filter(|l| !l.trim().is_empty()).count();
        assert_eq!(lines, 1, "{args:?}: not one line:\n{text}");
    }
}

/// Cartographer's pure localization in a submap-graph state of the simulated office, from a
/// known start: the Cartographer localization pipeline is picked, the trajectory follows the
/// mapping run's, temporary submaps are trimmed to three, new nodes are tied to the frozen
/// submaps, and the map written is the frozen one, unchanged; one thread gives the same run.
/// From an unknown start, the global search finds the robot.
#[test]
fn cartographer_pure_localization_in_a_submap_graph_state() {
    let dir = tempfile::tempdir().unwrap();
    let (a, state) = (dir.path().join("map"), dir.path().join("carto.state"));
    run_ok(&mut slam_run(
        "pipelines/cartographer.toml",
        "sim:office",
        &a,
        &["--save-state", state.to_str().unwrap()],
    ));
    let mapped = tum_poses(&a.join("trajectory.tum"));
    let start = pose_arg(&mapped[0].1);
    let b = dir.path().join("known");
    run_ok(&mut localize(
        "sim:office",
        &b,
        &[
            "--state",
            state.to_str().unwrap(),
            "--initial-pose",
            start.as_str(),
        ],
    ));
    let j = run_json(&b);
    assert_eq!(j["pipeline_name"], "Cartographer localization");
    let stats = &j["map_store_stats"];
    let stat = |k: &str| {
        stats[k]
            .as_f64()
            .unwrap_or_else(|| panic!("no {k}: {stats}"))
    };
    assert!(stat("submaps_trimmed") > 0.0, "{stats}");
    assert!(stat("constraints_to_frozen_kept") > 0.0, "{stats}");
    let d = distances(&tum_poses(&b.join("trajectory.tum")), &mapped);
    assert!(d.len() > 800, "{} poses compared", d.len());
    assert!(mean(&d) < 0.05, "{} m from the mapping run", mean(&d));
    assert!(d.iter().cloned().fold(0.0, f64::max) < 0.3);
    assert!(
        std::fs::read(a.join("map.pgm")).unwrap() == std::fs::read(b.join("map.pgm")).unwrap(),
        "the frozen map changed"
    );

    // The same run on one thread: the same trajectory to the bit (the constraint searches
    // run on a background pool, joined in a fixed order).
    let one = dir.path().join("one-thread");
    run_ok(
        localize(
            "sim:office",
            &one,
            &[
                "--state",
                state.to_str().unwrap(),
                "--initial-pose",
                start.as_str(),
            ],
        )
        .env("RAYON_NUM_THREADS", "1"),
    );
    assert!(
        std::fs::read(one.join("trajectory.tum")).unwrap()
            == std::fs::read(b.join("trajectory.tum")).unwrap(),
        "one thread localizes differently"
    );

    // Unknown start, half-way through the drive: found by the global search.
    let c = dir.path().join("unknown");
    run_ok(&mut localize(
        "sim:office",
        &c,
        &["--state", state.to_str().unwrap(), "--time-window", "50.."],
    ));
    let found = tum_poses(&c.join("trajectory.tum"));
    let d = distances(&found, &mapped);
    let late = &d[d.len() / 2..];
    assert!(
        late.iter().cloned().fold(0.0, f64::max) < 0.3,
        "the second half of the unknown-start run is {} m off at worst",
        late.iter().cloned().fold(0.0, f64::max)
    );
    assert!(
        run_json(&c)["map_store_stats"]["global_searches"]
            .as_f64()
            .unwrap()
            > 0.0
    );
}

fn dataset(rel: &str) -> PathBuf {
    slam_core::datasets::require_dataset(rel)
}

/// Maps `window` of `bag` with `cartographer.toml` into `dir/first` and saves the state as
/// `dir/first.state`, which it returns.
fn map_and_save(bag: &str, window: &str, dir: &Path) -> PathBuf {
    let state = dir.join("first.state");
    run_ok(&mut slam_run(
        "pipelines/cartographer.toml",
        bag,
        &dir.join("first"),
        &[
            "--time-window",
            window,
            "--save-state",
            state.to_str().unwrap(),
        ],
    ));
    state
}

/// `slam localize` of `window` of `bag` in `state` from `initial_pose`, evaluated on `rels`,
/// into `out`: its run.json.
fn localize_slice(
    bag: &str,
    out: &Path,
    state: &str,
    initial_pose: &str,
    window: &str,
    rels: &str,
) -> serde_json::Value {
    run_ok(&mut localize(
        bag,
        out,
        &[
            "--state",
            state,
            "--initial-pose",
            initial_pose,
            "--time-window",
            window,
            "--relations",
            rels,
        ],
    ));
    run_json(out)
}

/// Relations used, mean and worst absolute translation error of a run (Freiburg variant).
fn relations_error(run: &serde_json::Value) -> (u64, f64, f64) {
    let r = &run["evaluation"]["relations_freiburg"];
    (
        r["n_used"].as_u64().unwrap(),
        r["translation_abs"]["mean"].as_f64().unwrap(),
        r["translation_abs"]["max"].as_f64().unwrap(),
    )
}

/// A bounded real-log run (FR079, 230 s of its 1061): map 0..200 s with Cartographer and
/// save, localize 200..230 s in the state from its last pose. The localized trajectory scores
/// on the relations of that slice about as SLAM does, stays with the continued SLAM run of
/// the same slice (same frame: both start from the state), and is tied to the frozen map by
/// constraints, with no map written.
#[test]
fn pure_localization_on_a_real_log_slice() {
    let bag = dataset("bags/benchmark/fr079.orig.bag");
    let rels = dataset("relations/fr079.relations");
    let (bag, rels) = (bag.to_str().unwrap(), rels.to_str().unwrap());
    let dir = tempfile::tempdir().unwrap();
    let state = map_and_save(bag, "..200", dir.path());
    let state_arg = state.to_str().unwrap();
    let slam_dir = dir.path().join("slam");
    run_ok(&mut slam_run(
        "pipelines/cartographer.toml",
        bag,
        &slam_dir,
        &["--time-window", "200..230", "--continue", state_arg],
    ));
    let loc = dir.path().join("loc");
    let j = localize_slice(bag, &loc, state_arg, "last", "200..230", rels);
    let (n, t, _) = relations_error(&j);
    assert!(n >= 25, "{n} relations in the slice");
    // SLAM scores about 0.04 m on FR079; odometry 6.5 m over the whole log.
    assert!(t < 0.08, "relations error {t} m on {n} relations");
    let stats = &j["map_store_stats"];
    assert!(
        stats["constraints_to_frozen_kept"].as_f64().unwrap() > 0.0,
        "{stats}"
    );
    assert_eq!(stats["connected"].as_f64(), Some(1.0), "{stats}");
    let d = distances(
        &tum_poses(&loc.join("trajectory.tum")),
        &tum_poses(&slam_dir.join("trajectory.tum")),
    );
    assert!(d.len() > 100, "{} poses compared", d.len());
    let worst = d.iter().cloned().fold(0.0, f64::max);
    assert!(
        mean(&d) < 0.1 && worst < 0.3,
        "{} m from SLAM on average, {worst} m at worst",
        mean(&d)
    );
}

/// Intel's failure slice (docs/localization.md, "Localization in a saved first half"): map
/// 0..700 s and save, localize 2240..2420 s from the pose the full-log `cartographer.toml` run
/// (seed 1) has at 2240 s, near the start, so in the same frame as the 0..700 map. From 2260 s
/// the robot drives through a room the map lacks; with a 7-m constraint window its scans
/// matched walls 4-10 m off (score >= 0.55), and once the trimmer dropped the constraints of
/// the nodes before the room those moved the kept window by metres (relations 0.10 m on
/// average, 5.6 m at worst). The shipped pipeline's 2-m window holds it (0.016 m, 0.054 m).
#[test]
fn pure_localization_holds_through_ground_the_map_lacks() {
    let bag = dataset("bags/benchmark/intel.orig.bag");
    let rels = dataset("relations/intel.relations");
    let (bag, rels) = (bag.to_str().unwrap(), rels.to_str().unwrap());
    let dir = tempfile::tempdir().unwrap();
    let state = map_and_save(bag, "..700", dir.path());
    let state_arg = state.to_str().unwrap();
    let loc = dir.path().join("loc");
    // The full-log run's pose at 2240.0 s (its trajectory.tum, stamp 976055097.34).
    let start = pose_arg(&Pose2::new(-0.0351, -0.0406, -3.06193));
    let j = localize_slice(bag, &loc, state_arg, &start, "2240..2420", rels);
    let (n, t, worst) = relations_error(&j);
    assert!(n >= 90, "{n} relations in the slice");
    // The full-log SLAM run scores about 0.02 m on Intel.
    assert!(
        t < 0.04 && worst < 0.3,
        "relations error {t} m on average, {worst} m at worst, on {n} relations"
    );
    assert_eq!(j["map_store_stats"]["connected"].as_f64(), Some(1.0));
}
