//! tinySLAM on the simulator: accuracy against ground truth, reproducibility, and
//! independence from the thread count.

use slam_tests::{ate_rmse, in_pool, pipeline, run, same_bits, simulate};

#[test]
fn tinyslam_beats_odometry_by_far_on_the_simulated_office() {
    let (log, gt) = simulate("office", 7, None);
    let slam = run(&pipeline("tinyslam.toml"), &[], &log, 7).unwrap();
    let odom = run(&pipeline("odometry.toml"), &[], &log, 7).unwrap();
    assert_eq!(slam.trajectory.len(), log.scans.len(), "one pose per scan");
    let (e_slam, e_odom) = (
        ate_rmse(&gt, &slam.trajectory),
        ate_rmse(&gt, &odom.trajectory),
    );
    eprintln!("office: tinySLAM ATE RMSE {e_slam:.4} m, odometry {e_odom:.4} m");
    assert!(e_slam < 0.25, "tinySLAM ATE RMSE {e_slam} m");
    assert!(
        e_slam < 0.5 * e_odom,
        "tinySLAM {e_slam} m vs odometry {e_odom} m"
    );
}

#[test]
fn improved_tinyslam_stays_accurate_on_the_simulated_office() {
    let (log, gt) = simulate("office", 7, None);
    let slam = run(&pipeline("tinyslam-improved.toml"), &[], &log, 7).unwrap();
    let e = ate_rmse(&gt, &slam.trajectory);
    eprintln!("office: improved tinySLAM ATE RMSE {e:.4} m");
    assert!(e < 0.15, "ATE RMSE {e} m");
}

#[test]
fn odometry_pipeline_reproduces_raw_odometry() {
    let (log, _) = simulate("office", 2, Some(200));
    let out = run(&pipeline("odometry.toml"), &[], &log, 0).unwrap();
    let track = slam_engine::OdometryTrack::new(&log.odometry);
    for p in &out.trajectory {
        let o = track.at(p.stamp).unwrap();
        assert!(
            (o.x - p.pose.x).abs() < 1e-9 && (o.y - p.pose.y).abs() < 1e-9,
            "{o:?} vs {:?}",
            p.pose
        );
    }
}

#[test]
fn same_seed_same_trajectory_other_seed_other_trajectory() {
    let (log, _) = simulate("office", 4, Some(300));
    let a = run(&pipeline("tinyslam.toml"), &[], &log, 42).unwrap();
    let b = run(&pipeline("tinyslam.toml"), &[], &log, 42).unwrap();
    let c = run(&pipeline("tinyslam.toml"), &[], &log, 43).unwrap();
    assert!(same_bits(&a.trajectory, &b.trajectory));
    assert!(slam_tests::same_map(&a.map, &b.map));
    assert!(
        !same_bits(&a.trajectory, &c.trajectory),
        "the seed reaches the Monte-Carlo matcher"
    );
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let (log, _) = simulate("office", 4, Some(200));
    let with = |threads| {
        in_pool(threads, || {
            run(&pipeline("tinyslam.toml"), &[], &log, 9).unwrap()
        })
    };
    let one = with(1);
    let three = with(3);
    assert!(same_bits(&one.trajectory, &three.trajectory));
}

#[test]
fn skipped_scans_are_placed_between_their_processed_neighbours() {
    let (log, gt) = simulate("office", 4, Some(300));
    let out = run(
        &pipeline("tinyslam.toml"),
        &["tracker.min_travel=0.5", "tracker.min_rotation=0.3"],
        &log,
        1,
    )
    .unwrap();
    assert_eq!(out.trajectory.len(), log.scans.len());
    assert!(
        out.processed_scans < log.scans.len() / 3,
        "gate skipped scans: {}",
        out.processed_scans
    );
    assert!(out.processed_scans > 5);
    // One hypothesis and no back end: a processed scan's final pose is its online pose. A
    // skipped scan's online pose hangs from the scan before it; its final pose also uses
    // the scan after it, which spreads the matcher's correction over the interval.
    let unchanged = out
        .trajectory
        .iter()
        .zip(&out.trajectory_online)
        .filter(|(f, o)| f.pose == o.pose)
        .count();
    assert!(unchanged >= out.processed_scans, "{unchanged} unchanged");
    assert!(unchanged < log.scans.len() / 2, "{unchanged} unchanged");
    let (e_final, e_online) = (
        ate_rmse(&gt, &out.trajectory),
        ate_rmse(&gt, &out.trajectory_online),
    );
    eprintln!("gated tinySLAM: ATE RMSE final {e_final:.4} m, online {e_online:.4} m");
    assert!(e_final < e_online, "final {e_final} m, online {e_online} m");
}
