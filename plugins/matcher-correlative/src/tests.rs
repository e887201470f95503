use super::*;
use cells_odds::{OddsParams, ProbabilityOdds};
use matcher_least_squares::{LeastSquaresMatcher, LeastSquaresParams};
use slam_core::grid::TiledGrid;
use slam_core::params::ParamValues;
use slam_core::stages::CellModel;
use slam_core::{Scan, StampedPose, normalize_angle};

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

/// Scans 0..60 inserted at their true poses into clamped-odds cells (Cartographer's).
fn map_of(scans: &[Scan], gt: &[StampedPose]) -> TiledGrid {
    let cells = ProbabilityOdds::new(OddsParams::default()).unwrap();
    let mut g = TiledGrid::new(0.05, vec![0.5]);
    for k in 0..60 {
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
        normalize_angle(a.theta - b.theta).abs(),
    )
}

const CTX: MatchContext = MatchContext {
    step: 0,
    hypothesis: 0,
};

/// Offsets (m, m, rad) inside the default window (0.1 m, 0.349 rad).
const INSIDE: [(f64, f64, f64); 6] = [
    (0.08, -0.06, 0.3),
    (-0.07, 0.08, -0.3),
    (0.09, 0.0, 0.15),
    (0.0, -0.09, -0.2),
    (-0.05, -0.05, 0.33),
    (0.06, 0.07, -0.1),
];

#[test]
fn recovers_perturbations_inside_its_window_and_not_beyond() {
    let (scans, gt) = office();
    let grid = map_of(&scans, &gt);
    let view = grid.view();
    let m = CorrelativeMatcher::new(CorrelativeParams::default()).unwrap();
    let mut worst = (0.0f64, 0.0f64);
    for k in [20usize, 35, 50] {
        let truth = gt[k].pose;
        for (dx, dy, dt) in INSIDE {
            let guess = Pose2::new(truth.x + dx, truth.y + dy, truth.theta + dt);
            let r = m.match_scan(&scans[k].view(), &view, &guess, &CTX).unwrap();
            let (et, er) = err(&r.pose, &truth);
            eprintln!("scan {k} offset ({dx}, {dy}, {dt}): {et:.4} m {er:.4} rad");
            worst = (worst.0.max(et), worst.1.max(er));
            assert!(r.score > r.initial_score && r.evaluations > 1000, "{r:?}");
        }
        // 0.3 m off is beyond the 0.1-m window: it moves at most 0.1 m on each axis.
        let guess = Pose2::new(truth.x + 0.3, truth.y, truth.theta);
        let r = m.match_scan(&scans[k].view(), &view, &guess, &CTX).unwrap();
        let (et, _) = err(&r.pose, &truth);
        assert!(et > 0.15, "scan {k}: {et} m from 0.3 m off");
    }
    // The answer is on the window's lattice, whole cells (5 cm) from the guess, and the
    // walls are held in 5-cm cells: within about a cell, and within a few angular steps.
    assert!(worst.0 < 0.06 && worst.1 < 0.01, "worst {worst:?}");
}

#[test]
fn scores_the_points_least_squares_scores_with_its_search() {
    let (scans, gt) = office();
    let grid = map_of(&scans, &gt);
    // Score tolerance 0: Cartographer's search as least_squares runs it.
    let c = CorrelativeMatcher::new(CorrelativeParams {
        score_tolerance: 0.0,
        ..Default::default()
    })
    .unwrap();
    let l = LeastSquaresMatcher::new(LeastSquaresParams::default()).unwrap();
    let k = 40;
    let s = scans[k].view();
    assert_eq!(c.points(&s), l.points(&s));
    let truth = gt[k].pose;
    let guess = Pose2::new(truth.x + 0.05, truth.y - 0.04, truth.theta + 0.1);
    let r = c.match_scan(&s, &grid.view(), &guess, &CTX).unwrap();
    let (pose, score, n) = correlative_search(&l.points(&s), &grid.view(), &guess, &c.options());
    assert_eq!((r.pose, r.score, r.evaluations), (pose, score, n));
    assert_eq!(
        r.initial_score,
        mean_probability(&l.points(&s), &grid.view(), 0.1, &guess)
    );
}

/// With a score tolerance, a candidate within it of the best that lies nearer the guess wins:
/// from the true pose the guess stays, where the plain search may move a cell along a wall.
#[test]
fn within_the_score_tolerance_the_guess_is_kept() {
    let (scans, gt, grid) = {
        let (s, g) = office();
        let m = map_of(&s, &g);
        (s, g, m)
    };
    let near = CorrelativeMatcher::new(CorrelativeParams::default()).unwrap();
    let plain = CorrelativeMatcher::new(CorrelativeParams {
        score_tolerance: 0.0,
        ..Default::default()
    })
    .unwrap();
    let mut moved = 0;
    for k in (5..60).step_by(5) {
        let truth = gt[k].pose;
        let s = scans[k].view();
        let a = near.match_scan(&s, &grid.view(), &truth, &CTX).unwrap();
        let b = plain.match_scan(&s, &grid.view(), &truth, &CTX).unwrap();
        assert!(
            b.score >= a.score && a.score >= b.score - 0.05,
            "{a:?} {b:?}"
        );
        assert!(err(&a.pose, &truth) <= err(&b.pose, &truth) || a.pose == truth);
        assert_eq!(a.pose, truth, "scan {k}: {a:?}");
        moved += usize::from(b.pose != truth);
    }
    assert!(moved > 0, "the plain search moved none of the true poses");
}

#[test]
fn the_same_input_gives_the_same_answer_bit_for_bit() {
    let (scans, gt) = office();
    let grid = map_of(&scans, &gt);
    let t = gt[25].pose;
    let guess = Pose2::new(t.x + 0.06, t.y + 0.02, t.theta - 0.2);
    let bits = |r: &MatchResult| {
        [r.pose.x, r.pose.y, r.pose.theta, r.score, r.initial_score].map(f64::to_bits)
    };
    let a = CorrelativeMatcher::new(CorrelativeParams::default()).unwrap();
    let b = CorrelativeMatcher::new(CorrelativeParams::default()).unwrap();
    let first = a
        .match_scan(&scans[25].view(), &grid.view(), &guess, &CTX)
        .unwrap();
    for m in [&a, &b] {
        let again = m
            .match_scan(&scans[25].view(), &grid.view(), &guess, &CTX)
            .unwrap();
        assert_eq!(bits(&first), bits(&again));
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    assert!(
        CorrelativeMatcher::new(CorrelativeParams {
            min_range: 5.0,
            max_range: 1.0,
            ..Default::default()
        })
        .is_err()
    );
    let m = CorrelativeMatcher::new(CorrelativeParams::default()).unwrap();
    let g = TiledGrid::new(0.05, vec![0.5]);
    let s = Scan::default();
    let nan = Pose2::new(0.0, f64::NAN, 0.0);
    let e = m.match_scan(&s.view(), &g.view(), &nan, &CTX).unwrap_err();
    assert!(e.to_string().contains("not finite"), "{e}");
    let r = m
        .match_scan(&s.view(), &g.view(), &Pose2::IDENTITY, &CTX)
        .unwrap();
    assert_eq!((r.pose, r.evaluations), (Pose2::IDENTITY, 0));
    // A scan on an empty map: every candidate reads unknown, the guess (no penalty) wins.
    let (scans, _) = office();
    let guess = Pose2::new(1.0, 2.0, 0.5);
    let r = m
        .match_scan(&scans[10].view(), &g.view(), &guess, &CTX)
        .unwrap();
    assert_eq!(r.pose, guess);
    let f = &plugins()[0];
    let info = f.info();
    assert_eq!(info.name, "correlative");
    assert!(matches!(
        f.create(&ParamValues::defaults(&info.params), 0).unwrap(),
        Stage::ScanMatcher(_)
    ));
}
