//! Localization on a frozen map (`pipelines/localize-amcl.toml`: the `odometry_model`
//! tracker and the `frozen_grid_particles` store, docs/localization.md) on the simulator,
//! whose world is rendered as the map: the map frame is the world frame, so poses are
//! compared with the ground truth as they are.

use std::path::{Path, PathBuf};

use rand::RngExt;
use slam_core::{Pose2, StampedPose, normalize_angle};
use slam_io::{Log, MapMode, OccupancyImage};
use slam_tests::{in_pool, pipeline, resolve, same_run};

/// Convergence as docs/localization.md states it: within 0.3 m and 0.2 rad of the truth.
const CONVERGED_M: f64 = 0.3;
const CONVERGED_RAD: f64 = 0.2;

/// The simulated world rendered at 5 cm as a scale-mode map_server map in `dir`.
fn world_map(world: &str, dir: &Path) -> PathBuf {
    let w = slam_sim::World::builtin(world).expect("a built-in world");
    let img = OccupancyImage::from(slam_sim::render_world(&w, 0.05));
    slam_io::write_map_server_mode(dir, "map", &img, MapMode::Scale).unwrap();
    dir.join("map.yaml")
}

struct Localized {
    out: slam_engine::RunOutput,
    /// The store's pose at each processed scan: (scan index, pose).
    processed: Vec<(usize, Pose2)>,
}

fn localize(map: &Path, log: &Log, start: Option<Pose2>, seed: u64, extra: &[&str]) -> Localized {
    let mut sets = vec![format!("map_store.map={:?}", map.display().to_string())];
    if let Some(p) = start {
        sets.push(format!(
            "map_store.initial_pose=\"{},{},{}\"",
            p.x, p.y, p.theta
        ));
    }
    sets.extend(extra.iter().map(|s| s.to_string()));
    let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
    let (p, registry) = resolve(&pipeline("localize-amcl.toml"), &sets).unwrap();
    let mut stages = slam_tests::build(&p, &registry, seed, |s| s).unwrap();
    let out = slam_engine::run(log, &mut stages, None).unwrap();
    let best = stages.map_store.best();
    let processed = stages
        .map_store
        .trajectory(best)
        .iter()
        .map(|t| (t.scan_index as usize, t.pose))
        .collect();
    Localized { out, processed }
}

fn error(a: &Pose2, b: &Pose2) -> (f64, f64) {
    (
        (a.x - b.x).hypot(a.y - b.y),
        normalize_angle(a.theta - b.theta).abs(),
    )
}

/// RMSE of the positions against the truth, no alignment (the map frame is the world's).
fn rmse(gt: &[StampedPose], est: &[StampedPose]) -> f64 {
    assert_eq!(gt.len(), est.len());
    let s: f64 = gt
        .iter()
        .zip(est)
        .map(|(g, e)| error(&g.pose, &e.pose).0.powi(2))
        .sum();
    (s / gt.len() as f64).sqrt()
}

#[test]
fn tracks_the_simulated_office_from_a_known_start() {
    let dir = tempfile::tempdir().unwrap();
    let map = world_map("office", dir.path());
    let (log, gt) = slam_tests::simulate("office", 3, Some(900));
    let files = |d: &Path| -> Vec<Vec<u8>> {
        ["map.yaml", "map.png"]
            .iter()
            .map(|f| std::fs::read(d.join(f)).unwrap())
            .collect()
    };
    let before = files(dir.path());
    let run = localize(&map, &log, Some(gt[0].pose), 1, &[]);
    assert_eq!(
        before,
        files(dir.path()),
        "the map files are read, never written"
    );
    // The map handed out as the run's map is the map read: every wall cell of the world is
    // occupied in it, and nothing was added (no cell the world leaves free is occupied).
    let raster = run.out.map.as_ref().expect("the frozen map");
    let occupied = raster
        .cells
        .iter()
        .filter(|c| c.is_finite() && **c >= 0.65)
        .count();
    let walls = slam_sim::render_world(&slam_sim::World::builtin("office").unwrap(), 0.05)
        .cells
        .iter()
        .filter(|c| **c >= 0.65)
        .count();
    assert_eq!(occupied, walls, "the output map is the input map");
    let e = rmse(&gt, &run.out.trajectory);
    let worst = gt
        .iter()
        .zip(&run.out.trajectory)
        .map(|(g, t)| error(&g.pose, &t.pose).0)
        .fold(0.0, f64::max);
    println!(
        "office, 900 scans ({} processed): RMSE {e:.3} m, worst {worst:.3} m",
        run.out.processed_scans
    );
    assert!(e < 0.08, "RMSE {e} m");
    assert!(worst < 0.3, "worst {worst} m");
    // Odometry alone drifts further: the map is what keeps the estimate.
    let odo = slam_tests::run(&pipeline("odometry.toml"), &[], &log, 0).unwrap();
    let e_odo = slam_tests::ate_rmse(&gt, &odo.trajectory);
    assert!(e < e_odo, "localization {e} m vs odometry {e_odo} m");
}

/// Starts drawn from the simulated drive (seeded): the log from that scan on, localized
/// with no initial pose.
fn global_starts(world: &str, n: usize, seed: u64, scans: usize) -> Vec<(usize, bool, usize)> {
    let dir = tempfile::tempdir().unwrap();
    let map = world_map(world, dir.path());
    let (log, gt) = slam_tests::simulate(world, 7, None);
    let mut rng = slam_core::rng::stream(seed, &[]);
    (0..n)
        .map(|k| {
            let s = rng.random_range(0..log.scans.len() - scans);
            let mut part = log.clone();
            part.scans = log.scans[s..s + scans].to_vec();
            let run = localize(&map, &part, None, k as u64, &[]);
            // Converged at the 10th processed scan and after.
            let ok = run.processed.len() >= 10
                && run.processed[9..].iter().all(|(i, p)| {
                    let (d, a) = error(p, &gt[s + i].pose);
                    d <= CONVERGED_M && a <= CONVERGED_RAD
                });
            if !ok {
                let errs: Vec<(usize, f64, f64)> = run
                    .processed
                    .iter()
                    .map(|(i, p)| {
                        let (d, a) = error(p, &gt[s + i].pose);
                        (*i, (d * 100.0).round() / 100.0, (a * 100.0).round() / 100.0)
                    })
                    .collect();
                println!("{world} start {s}: {errs:?}");
            }
            (s, ok, run.processed.len())
        })
        .collect()
}

#[test]
fn global_localization_converges_within_ten_scans_from_seeded_unknown_starts() {
    // Not `corridor` nor `loop`: each has a rotational twin (the same walls 15–45 m away,
    // turned by π), which a few scans cannot tell from the start (docs/localization.md).
    let r = global_starts("office", 5, 11, 120);
    println!("office: {r:?}");
    let ok = r.iter().filter(|x| x.1).count();
    assert_eq!(ok, r.len(), "office: {r:?}");
}

/// The 100-start figure of docs/localization.md (`cargo test --release -p slam-tests --test
/// localization -- --ignored --nocapture`).
#[test]
#[ignore]
fn global_localization_from_100_starts() {
    let worlds = std::env::var("SLAM_LOC_WORLDS").unwrap_or_else(|_| "office,corridor,loop".into());
    for world in worlds.split(',') {
        let r = global_starts(world, 100, 24, 120);
        let ok = r.iter().filter(|x| x.1).count();
        println!(
            "{world}: {ok}/100 converged within 10 processed scans; failed starts {:?}",
            r.iter().filter(|x| !x.1).map(|x| x.0).collect::<Vec<_>>()
        );
    }
}

#[test]
fn same_seed_gives_the_same_trajectory_whatever_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let map = world_map("office", dir.path());
    let (log, gt) = slam_tests::simulate("office", 5, Some(300));
    for start in [Some(gt[0].pose), None] {
        let a = in_pool(1, || localize(&map, &log, start, 4, &[]).out);
        let b = in_pool(2, || localize(&map, &log, start, 4, &[]).out);
        assert!(same_run(&a, &b), "start {start:?}");
        let c = in_pool(2, || localize(&map, &log, start, 5, &[]).out);
        assert!(!same_run(&a, &c), "another seed draws other particles");
    }
}

#[test]
fn without_a_map_or_with_a_bad_one_the_store_refuses_in_one_line() {
    let (log, _) = slam_tests::simulate("office", 1, Some(20));
    let (p, registry) = resolve(&pipeline("localize-amcl.toml"), &[]).unwrap();
    let mut stages = slam_tests::build(&p, &registry, 0, |s| s).unwrap();
    let e = slam_engine::run(&log, &mut stages, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("frozen_grid_particles") && e.contains("no map"),
        "{e}"
    );
    let e = resolve(
        &pipeline("localize-amcl.toml"),
        &["map_store.map=\"/nonexistent/m.yaml\""],
    )
    .and_then(|(p, r)| slam_tests::build(&p, &r, 0, |s| s).map(|_| ()))
    .unwrap_err();
    assert!(
        e.contains("/nonexistent/m.yaml") && !e.contains('\n'),
        "{e}"
    );
    let e = resolve(
        &pipeline("localize-amcl.toml"),
        &["map_store.initial_pose=\"1,2\""],
    )
    .and_then(|(p, r)| slam_tests::build(&p, &r, 0, |s| s).map(|_| ()))
    .unwrap_err();
    assert!(e.contains("initial_pose"), "{e}");
}
