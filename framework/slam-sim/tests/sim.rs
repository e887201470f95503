//! Behaviour of the public simulator API: determinism, sampling, range validity, exact
//! geometry, loop closure, odometry drift and strict TOML parsing.

use std::sync::OnceLock;

use slam_core::{Pose2, normalize_angle};
use slam_sim::{SimConfig, SimError, SimOutput, World, render_world, simulate};

/// The full default office run, shared by the tests that need the whole loop.
fn default_office() -> &'static SimOutput {
    static OUT: OnceLock<SimOutput> = OnceLock::new();
    OUT.get_or_init(|| simulate(&SimConfig::default()).expect("default config simulates"))
}

fn short(seed: u64, duration: f64) -> SimConfig {
    SimConfig {
        seed,
        duration_s: Some(duration),
        ..SimConfig::default()
    }
}

/// Every output value as bits, so equality means bit-identical.
fn fingerprint(out: &SimOutput) -> Vec<u64> {
    let mut v = Vec::new();
    for s in &out.log.scans {
        v.push(s.stamp.to_bits());
        v.push(s.angle_min.to_bits());
        v.push(s.angle_increment.to_bits());
        v.extend(s.ranges.iter().map(|r| u64::from(r.to_bits())));
    }
    for o in &out.log.odometry {
        v.extend([o.stamp, o.pose.x, o.pose.y, o.pose.theta].map(f64::to_bits));
    }
    for g in &out.ground_truth {
        v.extend([g.stamp, g.pose.x, g.pose.y, g.pose.theta].map(f64::to_bits));
    }
    v
}

#[test]
fn same_seed_is_bit_identical_and_seeds_differ() {
    let a = simulate(&short(3, 15.0)).unwrap();
    let b = simulate(&short(3, 15.0)).unwrap();
    let c = simulate(&short(4, 15.0)).unwrap();
    assert_eq!(fingerprint(&a), fingerprint(&b));
    assert_ne!(fingerprint(&a), fingerprint(&c));
    // The seed changes the noise, never the true motion.
    assert_eq!(a.ground_truth, c.ground_truth);
    assert_eq!(a.log.source, "simulator:office seed=3");
}

#[test]
fn scan_and_odometry_counts_follow_rates() {
    let cfg = SimConfig {
        scan_rate_hz: 10.0,
        odom_rate_hz: 50.0,
        ..short(0, 12.3)
    };
    let out = simulate(&cfg).unwrap();
    let scans = &out.log.scans;
    assert_eq!(scans.len(), 123);
    assert_eq!(out.ground_truth.len(), 123);
    assert_eq!(scans[0].stamp, 1000.0);
    assert!((scans[1].stamp - scans[0].stamp - 0.1).abs() < 1e-9);
    let odom = &out.log.odometry;
    assert_eq!(odom[0].stamp, 1000.0);
    assert!(odom.last().unwrap().stamp >= scans.last().unwrap().stamp);
    assert_eq!(
        odom.len(),
        12 * 50 + 10 + 1,
        "50 Hz through the last scan at 12.2 s"
    );
    assert!(odom.windows(2).all(|w| w[1].stamp > w[0].stamp));
    for (s, g) in scans.iter().zip(&out.ground_truth) {
        assert_eq!(s.stamp, g.stamp);
    }
}

#[test]
fn beam_geometry_and_ranges_are_valid() {
    let cfg = short(1, 20.0);
    let out = simulate(&cfg).unwrap();
    assert_eq!(out.log.laser_offset, Pose2::new(0.1, 0.0, 0.0));
    let no_return = (cfg.range_max + 1.0) as f32;
    let (mut hits, mut misses) = (0usize, 0usize);
    for s in &out.log.scans {
        assert_eq!(s.ranges.len(), 271);
        assert!((s.angle_min + 135f64.to_radians()).abs() < 1e-12);
        assert!((s.angle_min + 270.0 * s.angle_increment - 135f64.to_radians()).abs() < 1e-12);
        assert_eq!((s.range_min, s.range_max), (0.05, 20.0));
        for &r in &s.ranges {
            if r == no_return {
                misses += 1;
            } else {
                assert!((s.range_min..=s.range_max).contains(&r), "range {r}");
                hits += 1;
            }
        }
    }
    // Mostly hits indoors; ~0.5 % dropouts plus long views down the corridor.
    assert!(
        misses > 0 && hits > 20 * misses,
        "hits {hits} misses {misses}"
    );
}

/// Exact distance along a ray from `(ox, oy)` at world angle `a` to the axis-aligned box
/// `[x0, x1] × [y0, y1]` that contains the origin.
fn box_distance(ox: f64, oy: f64, a: f64, (x0, y0, x1, y1): (f64, f64, f64, f64)) -> f64 {
    let (s, c) = a.sin_cos();
    let tx = if c > 0.0 {
        (x1 - ox) / c
    } else if c < 0.0 {
        (x0 - ox) / c
    } else {
        f64::INFINITY
    };
    let ty = if s > 0.0 {
        (y1 - oy) / s
    } else if s < 0.0 {
        (y0 - oy) / s
    } else {
        f64::INFINITY
    };
    tx.min(ty)
}

#[test]
fn noiseless_ranges_equal_exact_wall_distances() {
    let room = (0.0, 0.0, 10.0, 6.0);
    let text = r#"
        world = "box"
        [[wall]]
        from = [0.0, 0.0]
        to = [10.0, 0.0]
        [[wall]]
        from = [10.0, 0.0]
        to = [10.0, 6.0]
        [[wall]]
        from = [10.0, 6.0]
        to = [0.0, 6.0]
        [[wall]]
        from = [0.0, 6.0]
        to = [0.0, 0.0]
        [[waypoint]]
        at = [2.0, 2.0]
        [[waypoint]]
        at = [8.0, 2.0]
        [[waypoint]]
        at = [8.0, 4.5]
    "#;
    let cfg = SimConfig {
        laser_offset: Pose2::new(0.2, -0.05, 0.3),
        ..SimConfig::from_toml_str(text, "box.toml")
            .unwrap()
            .without_noise()
    };
    let out = simulate(&cfg).unwrap();
    assert_eq!(out.log.source, "simulator:box seed=0");
    let mut checked = 0;
    for (scan, gt) in out.log.scans.iter().zip(&out.ground_truth).step_by(7) {
        let laser = gt.pose.compose(&cfg.laser_offset);
        for (i, &r) in scan.ranges.iter().enumerate() {
            let a = laser.theta + scan.angle_min + i as f64 * scan.angle_increment;
            let expect = box_distance(laser.x, laser.y, a, room);
            assert!(
                (f64::from(r) - expect).abs() < 1e-5,
                "scan at {} beam {i}: {r} vs {expect}",
                scan.stamp
            );
            checked += 1;
        }
    }
    assert!(checked > 271 * 10);
}

#[test]
fn noiseless_office_first_scan_matches_floor_plan() {
    let out = simulate(&short(0, 0.5).without_noise()).unwrap();
    let gt = out.ground_truth[0].pose;
    assert_eq!(gt, Pose2::new(9.0, 5.0, 0.0));
    let scan = &out.log.scans[0];
    let beam = |deg: f64| {
        let i = ((deg.to_radians() - scan.angle_min) / scan.angle_increment).round() as usize;
        f64::from(scan.ranges[i])
    };
    // Laser at (9.1, 5): ahead the east end of the south corridor (x = 24), left the meeting
    // area's south wall (y = 6), right the rooms' wall (y = 4), no doors on those lines.
    assert!((beam(0.0) - 14.9).abs() < 1e-5, "{}", beam(0.0));
    assert!((beam(90.0) - 1.0).abs() < 1e-5, "{}", beam(90.0));
    assert!((beam(-90.0) - 1.0).abs() < 1e-5, "{}", beam(-90.0));
    // 45° left: reaches y = 6 at x = 10.1, a wall stretch (its door is at x 11–12).
    assert!((beam(45.0) - 2f64.sqrt()).abs() < 1e-5, "{}", beam(45.0));
}

#[test]
fn office_path_closes_the_loop_in_about_two_minutes() {
    let out = default_office();
    let first = out.ground_truth.first().unwrap().pose;
    let last = out.ground_truth.last().unwrap().pose;
    assert!(
        (first.x - last.x).hypot(first.y - last.y) < 1.0,
        "{first:?} {last:?}"
    );
    let n = out.log.scans.len();
    assert!((900..=1200).contains(&n), "{n} scans");
    // It really went around: the farthest point is across the building.
    let far = out
        .ground_truth
        .iter()
        .map(|g| (g.pose.x - first.x).hypot(g.pose.y - first.y))
        .fold(0.0, f64::max);
    assert!(far > 10.0, "{far}");
}

#[test]
fn default_odometry_drifts_clearly() {
    let out = default_office();
    let gt = out.ground_truth.last().unwrap();
    let odom = out
        .log
        .odometry
        .iter()
        .find(|o| o.stamp >= gt.stamp)
        .unwrap();
    let err = (odom.pose.x - gt.pose.x).hypot(odom.pose.y - gt.pose.y);
    assert!(err > 0.5, "end-point odometry error only {err} m");
    assert!(err < 10.0, "implausibly large drift {err} m");
}

#[test]
fn noiseless_odometry_equals_ground_truth() {
    let out = simulate(&short(5, 40.0).without_noise()).unwrap();
    let odom = &out.log.odometry;
    // 10 Hz scans and 50 Hz odometry share every fifth stamp.
    for (i, gt) in out.ground_truth.iter().enumerate() {
        let o = &odom[5 * i];
        assert!((o.stamp - gt.stamp).abs() < 1e-9);
        assert!(
            (o.pose.x - gt.pose.x).abs() < 1e-9,
            "{:?} {:?}",
            o.pose,
            gt.pose
        );
        assert!((o.pose.y - gt.pose.y).abs() < 1e-9);
        assert!(normalize_angle(o.pose.theta - gt.pose.theta).abs() < 1e-9);
    }
}

#[test]
fn unknown_world_key_is_reported_with_file_and_line() {
    let text = "[[wall]]\nfrom = [0.0, 0.0]\nto = [1.0, 0.0]\ncolour = \"red\"\n";
    let err = World::from_toml_str(text, "plan.toml").unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, SimError::Parse { line: 4, .. }), "{msg}");
    assert!(msg.starts_with("plan.toml:4:"), "{msg}");
    assert!(msg.contains("colour"), "{msg}");

    let err = SimConfig::from_toml_str("seed = 1\n\nbeam = 100\n", "sim.toml").unwrap_err();
    assert!(err.to_string().starts_with("sim.toml:3:"), "{err}");
    let err =
        SimConfig::from_toml_str("laser_offset = { x = 0.1, yaw = 0.0 }\n", "s.toml").unwrap_err();
    assert!(err.to_string().contains("yaw"), "{err}");
}

#[test]
fn toml_round_trips_and_files_load() {
    let cfg = SimConfig {
        seed: 9,
        duration_s: Some(3.0),
        waypoints: vec![[9.0, 5.0], [20.0, 5.0]],
        ..SimConfig::default()
    };
    assert_eq!(
        SimConfig::from_toml_str(&cfg.to_toml_string(), "x").unwrap(),
        cfg
    );
    assert_eq!(
        SimConfig::from_toml_str("", "empty.toml").unwrap(),
        SimConfig::default()
    );

    let office = World::builtin("office").unwrap();
    assert_eq!(
        World::from_toml_str(&office.to_toml_string(), "o").unwrap(),
        office
    );

    let dir = std::env::temp_dir().join(format!("slam-sim-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("office-copy.toml");
    std::fs::write(&path, office.to_toml_string()).unwrap();
    let loaded = SimConfig::from_toml_file(&path).unwrap();
    assert_eq!(loaded.walls, office.walls);
    assert_eq!(loaded.world, path.display().to_string());
    assert_eq!(World::from_toml_file(&path).unwrap(), office);
    let missing = SimConfig::from_toml_file(dir.join("nope.toml")).unwrap_err();
    assert!(matches!(missing, SimError::Io { .. }));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_setups_are_rejected_with_reasons() {
    let unknown = SimConfig::for_world("atrium");
    assert!(matches!(simulate(&unknown), Err(SimError::UnknownWorld(_))));
    let through_wall = SimConfig {
        waypoints: vec![[9.0, 5.0], [9.0, 8.0]],
        ..SimConfig::default()
    };
    let err = simulate(&through_wall).unwrap_err().to_string();
    assert!(err.contains("crosses wall"), "{err}");
    let bad = SimConfig {
        beams: 1,
        ..SimConfig::default()
    };
    assert!(simulate(&bad).unwrap_err().to_string().contains("beams"));
}

#[test]
fn builtin_worlds_have_safe_paths_and_expected_sizes() {
    for (name, w, h, min_len) in [
        ("office", 30.0, 20.0, 45.0),
        ("corridor", 60.0, 2.4, 50.0),
        ("loop", 40.0, 30.0, 120.0),
    ] {
        let world = World::builtin(name).unwrap();
        let (x0, y0, x1, y1) = world.bounds().unwrap();
        assert!(
            ((x1 - x0) - w).abs() < 1.01 && ((y1 - y0) - h).abs() < 1.01,
            "{name}"
        );
        assert!(
            world.path_length() >= min_len,
            "{name}: {}",
            world.path_length()
        );
        // Sample the legs densely: the robot never comes within 0.9 m of a wall.
        for leg in world.path.windows(2) {
            for k in 0..=100 {
                let t = k as f64 / 100.0;
                let p = [
                    leg[0][0] + (leg[1][0] - leg[0][0]) * t,
                    leg[0][1] + (leg[1][1] - leg[0][1]) * t,
                ];
                for wall in &world.walls {
                    let d = seg_dist(p, wall.from, wall.to);
                    assert!(d > 0.9, "{name}: {p:?} is {d} m from {wall:?}");
                }
            }
        }
        let cfg = SimConfig {
            duration_s: Some(1.0),
            ..SimConfig::for_world(name)
        };
        assert_eq!(simulate(&cfg).unwrap().log.scans.len(), 10);
    }
    assert_eq!(World::names(), ["office", "corridor", "loop"]);
    assert!(World::builtin("nowhere").is_none());
}

fn seg_dist(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let t = (((p[0] - a[0]) * ex + (p[1] - a[1]) * ey) / (ex * ex + ey * ey)).clamp(0.0, 1.0);
    (p[0] - a[0] - t * ex).hypot(p[1] - a[1] - t * ey)
}

#[test]
fn raster_marks_walls_and_leaves_corridors_free() {
    let world = World::builtin("office").unwrap();
    let r = render_world(&world, 0.05);
    assert_eq!(r.cells.len(), r.width * r.height);
    assert!(r.origin_x <= -1.0 && r.origin_y <= -1.0);
    assert!((r.width as f64 * 0.05) >= 32.0 && (r.height as f64 * 0.05) >= 22.0);
    assert_eq!(r.value_at(15.0, 4.0), Some(1.0), "corridor wall");
    assert_eq!(r.value_at(0.0, 10.0), Some(1.0), "shell");
    assert_eq!(r.value_at(15.0, 5.0), Some(0.0), "corridor centre");
    assert_eq!(r.value_at(10.0, 4.0), Some(0.0), "door opening");
    assert_eq!(r.value_at(-0.5, -0.5), Some(0.0), "margin");
    assert!(r.cells.iter().all(|&c| c == 0.0 || c == 1.0));
}
