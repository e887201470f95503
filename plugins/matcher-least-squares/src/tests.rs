use super::*;
use cells_odds::{OddsParams, ProbabilityOdds};
use slam_core::grid::TiledGrid;
use slam_core::params::ParamValues;
use slam_core::stages::CellModel;
use slam_core::{Scan, StampedPose};
use slam_scanmatch::{correlative, solver};

/// Noise-free simulated scans of the office world with their true poses.
fn office() -> (Vec<Scan>, Vec<StampedPose>) {
    let cfg = slam_sim::SimConfig {
        world: "office".into(),
        seed: 3,
        ..Default::default()
    }
    .without_noise();
    let out = slam_sim::simulate(&cfg).unwrap();
    let log = out.log;
    let scans = (0..log.scans.len()).map(|k| log.scan(k).0).collect();
    (scans, out.ground_truth)
}

/// A submap-like grid: scans `range` inserted at their true poses.
fn map_of(scans: &[Scan], gt: &[StampedPose], range: std::ops::Range<usize>) -> TiledGrid {
    let cells = ProbabilityOdds::new(OddsParams::default()).unwrap();
    let mut g = TiledGrid::new(0.05, vec![0.5]);
    for k in range {
        let fp = cells.footprint(&scans[k].view(), &gt[k].pose, 0.05);
        cells
            .integrate(&mut g.view_mut(&fp), &scans[k].view(), &gt[k].pose, 1.0)
            .unwrap();
    }
    g
}

fn err(a: &Pose2, b: &Pose2) -> (f64, f64) {
    (
        (a.x - b.x).hypot(a.y - b.y),
        slam_core::normalize_angle(a.theta - b.theta).abs(),
    )
}

#[test]
fn least_squares_converges_from_perturbed_starts() {
    let (scans, gt) = office();
    let grid = map_of(&scans, &gt, 0..60);
    let view = grid.view();
    // Occupied space alone: the optimum is the true pose.
    let m = LeastSquaresMatcher::new(LeastSquaresParams {
        translation_weight: 0.0,
        rotation_weight: 0.0,
        ..Default::default()
    })
    .unwrap();
    let ctx = MatchContext {
        step: 0,
        hypothesis: 0,
    };
    let mut worst = (0.0f64, 0.0f64);
    for (i, k) in [20usize, 35, 50].into_iter().enumerate() {
        for (j, d) in [
            (0.04, -0.03, 0.02),
            (-0.05, 0.02, -0.025),
            (0.03, 0.04, 0.0),
        ]
        .into_iter()
        .enumerate()
        {
            let truth = gt[k].pose;
            let guess = truth.compose(&Pose2::new(d.0, d.1, d.2));
            let r = m.match_scan(&scans[k].view(), &view, &guess, &ctx).unwrap();
            let (et, er) = err(&r.pose, &truth);
            let (gt_, gr) = err(&guess, &truth);
            eprintln!("scan {k} start {i}/{j}: {gt_:.3} m {gr:.3} rad -> {et:.4} m {er:.4} rad");
            assert!(r.score >= r.initial_score);
            worst = (worst.0.max(et), worst.1.max(er));
        }
    }
    // Half a cell: the map itself holds each wall in 5 cm cells.
    assert!(worst.0 < 0.02 && worst.1 < 0.004, "worst {worst:?}");
}

#[test]
fn default_weights_with_correlative_search_improve_the_guess() {
    let (scans, gt) = office();
    let grid = map_of(&scans, &gt, 0..60);
    let m = LeastSquaresMatcher::new(LeastSquaresParams {
        use_online_correlative_scan_matching: true,
        ..Default::default()
    })
    .unwrap();
    let ctx = MatchContext {
        step: 0,
        hypothesis: 0,
    };
    let truth = gt[40].pose;
    let guess = truth.compose(&Pose2::new(0.04, -0.03, 0.02));
    let r = m
        .match_scan(&scans[40].view(), &grid.view(), &guess, &ctx)
        .unwrap();
    let (et, er) = err(&r.pose, &truth);
    let (gt_, gr) = err(&guess, &truth);
    eprintln!("{et} {er} from {gt_} {gr}");
    // The search takes out the rotation; the translation residual then pulls the pose back
    // toward the guess's translation (Cartographer passes the prediction as its target).
    assert!(et < gt_ && er < 0.25 * gr, "{et} {er} from {gt_} {gr}");
}

#[test]
fn correlative_search_finds_large_offsets() {
    let (scans, gt) = office();
    let grid = map_of(&scans, &gt, 0..60);
    let m = LeastSquaresMatcher::new(LeastSquaresParams {
        use_online_correlative_scan_matching: true,
        ..Default::default()
    })
    .unwrap();
    let truth = gt[30].pose;
    let guess = truth.compose(&Pose2::new(0.08, -0.07, 0.2));
    let points = m.points(&scans[30].view());
    let (pose, score, n) = correlative_search(
        &points,
        &grid.view(),
        &guess,
        &CorrelativeOptions {
            linear_search_window: 0.1,
            angular_search_window: 0.35,
            translation_delta_cost_weight: 0.1,
            rotation_delta_cost_weight: 0.1,
            unknown_probability: 0.1,
        },
    );
    let (et, er) = err(&pose, &truth);
    assert!(n > 1000 && score > 0.3, "{n} {score}");
    assert!(et < 0.06 && er < 0.02, "{et} {er}");
}

#[test]
fn bad_input_is_an_error() {
    assert!(
        LeastSquaresMatcher::new(LeastSquaresParams {
            min_range: 5.0,
            max_range: 1.0,
            ..Default::default()
        })
        .is_err()
    );
    let m = LeastSquaresMatcher::new(LeastSquaresParams::default()).unwrap();
    let g = TiledGrid::new(0.05, vec![0.5]);
    let s = Scan::default();
    let ctx = MatchContext {
        step: 0,
        hypothesis: 0,
    };
    let nan = Pose2::new(f64::NAN, 0.0, 0.0);
    assert!(m.match_scan(&s.view(), &g.view(), &nan, &ctx).is_err());
    let r = m
        .match_scan(&s.view(), &g.view(), &Pose2::IDENTITY, &ctx)
        .unwrap();
    assert_eq!(r.pose, Pose2::IDENTITY);
    let f = &plugins()[0];
    let info = f.info();
    assert!(matches!(
        f.create(&ParamValues::defaults(&info.params), 0).unwrap(),
        Stage::ScanMatcher(_)
    ));
}

/// Every candidate scored the plain way: per point and offset, a grid lookup.
fn correlative_reference(
    points: &[Point],
    grid: &GridView<'_>,
    initial: &Pose2,
    o: &CorrelativeOptions,
) -> (Pose2, f64) {
    let res = grid.resolution();
    let step = correlative::angular_step(points, res);
    let n_ang = (o.angular_search_window / step).ceil() as i32;
    let n_lin = (o.linear_search_window / res).ceil() as i32;
    let mut best = (*initial, f64::NEG_INFINITY);
    for k in -n_ang..=n_ang {
        let dth = k as f64 * step;
        let rotated = Pose2::new(initial.x, initial.y, initial.theta + dth);
        for dy in -n_lin..=n_lin {
            for dx in -n_lin..=n_lin {
                let sum: f64 = points
                    .iter()
                    .map(|&(px, py)| {
                        let (wx, wy) = rotated.transform_point(px, py);
                        let (cx, cy) = grid.world_to_cell(wx, wy);
                        solver::probability(grid, o.unknown_probability, cx + dx, cy + dy) as f64
                    })
                    .sum();
                let (tx, ty) = (dx as f64 * res, dy as f64 * res);
                let penalty = (tx.hypot(ty) * o.translation_delta_cost_weight
                    + dth.abs() * o.rotation_delta_cost_weight)
                    .powi(2);
                let score = sum / points.len() as f64 * (-penalty).exp();
                if score > best.1 {
                    best = (
                        Pose2::new(
                            initial.x + tx,
                            initial.y + ty,
                            slam_core::normalize_angle(initial.theta + dth),
                        ),
                        score,
                    );
                }
            }
        }
    }
    best
}

#[test]
fn dense_correlative_search_agrees_with_plain_lookups() {
    let (scans, gt) = office();
    let grid = map_of(&scans, &gt, 0..40);
    let view = grid.view();
    let m = LeastSquaresMatcher::new(LeastSquaresParams::default()).unwrap();
    // Windows of ±1, ±2 (the default) and ±5 cells: the fixed-width and the general sums;
    // a guess near the map's edge takes the bounds-checked path for some points.
    for (k, window, shift) in [(10usize, 0.05, 0.0), (25, 0.1, 0.03), (39, 0.25, 0.08)] {
        let points = m.points(&scans[k].view());
        let o = CorrelativeOptions {
            linear_search_window: window,
            angular_search_window: 0.1,
            translation_delta_cost_weight: 0.1,
            rotation_delta_cost_weight: 0.1,
            unknown_probability: 0.1,
        };
        let t = gt[k].pose;
        let guess = Pose2::new(t.x + shift, t.y - shift, t.theta + 0.03);
        let (pose, score, n) = correlative_search(&points, &view, &guess, &o);
        let (ref_pose, ref_score) = correlative_reference(&points, &view, &guess, &o);
        assert!(n > 0);
        assert!((score - ref_score).abs() < 1e-5, "{score} vs {ref_score}");
        assert!(
            err(&pose, &ref_pose).0 < 1e-9 && err(&pose, &ref_pose).1 < 1e-9,
            "{pose:?} vs {ref_pose:?}"
        );
    }
}
