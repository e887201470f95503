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

/// Guesses 0.5 m and 20° off the true pose, in eight directions, for three scans.
fn far_guesses(gt: &[StampedPose]) -> Vec<(usize, Pose2, Pose2)> {
    let mut out = Vec::new();
    for k in [20usize, 35, 50] {
        let truth = gt[k].pose;
        for i in 0..8 {
            let a = i as f64 * std::f64::consts::FRAC_PI_4;
            let turn = if i % 2 == 0 { 20.0 } else { -20.0f64 };
            let guess = Pose2::new(
                truth.x + 0.5 * a.cos(),
                truth.y + 0.5 * a.sin(),
                truth.theta + turn.to_radians(),
            );
            out.push((k, truth, guess));
        }
    }
    out
}

#[test]
fn recovers_guesses_half_a_metre_and_twenty_degrees_off_where_least_squares_fails() {
    let (scans, gt) = office();
    let grid = map_of(&scans, &gt);
    let view = grid.view();
    let bnb = BranchAndBoundMatcher::new(BranchAndBoundParams::default()).unwrap();
    // Cartographer's local matcher as pipelines/cartographer.toml runs it: the real-time
    // correlative search (0.1 m, 20°) before least squares.
    let lsq = LeastSquaresMatcher::new(LeastSquaresParams {
        use_online_correlative_scan_matching: true,
        ..Default::default()
    })
    .unwrap();
    let plain = LeastSquaresMatcher::new(LeastSquaresParams::default()).unwrap();
    let (mut worst, mut lsq_failed, mut plain_failed) = ((0.0f64, 0.0f64), 0, 0);
    let guesses = far_guesses(&gt);
    for &(k, truth, guess) in &guesses {
        let s = scans[k].view();
        let r = bnb.match_scan(&s, &view, &guess, &CTX).unwrap();
        let (et, er) = err(&r.pose, &truth);
        worst = (worst.0.max(et), worst.1.max(er));
        assert!(r.score > 0.55 && r.score >= r.initial_score, "{r:?}");
        assert!(r.evaluations > 0);
        let l = lsq.match_scan(&s, &view, &guess, &CTX).unwrap();
        let (lt, lr) = err(&l.pose, &truth);
        let q = plain.match_scan(&s, &view, &guess, &CTX).unwrap();
        let (qt, qr) = err(&q.pose, &truth);
        eprintln!(
            "scan {k}: b&b {et:.3} m {er:.4} rad ({} candidates), least squares {lt:.3} m {lr:.3} rad, without correlative {qt:.3} m {qr:.3} rad",
            r.evaluations
        );
        lsq_failed += usize::from(lt > 0.1 || lr > 0.05);
        plain_failed += usize::from(qt > 0.1 || qr > 0.05);
    }
    // Within a cell and a few angular steps: the answer lies on the search's lattice.
    assert!(worst.0 < 0.05 && worst.1 < 0.02, "worst {worst:?}");
    // Least squares, with or without its correlative window, leaves most of them off.
    assert!(
        lsq_failed * 2 >= guesses.len() && plain_failed * 2 >= guesses.len(),
        "least squares failed {lsq_failed}, without correlative {plain_failed} of {}",
        guesses.len()
    );
}

#[test]
fn without_a_pose_above_min_score_the_guess_is_returned_with_its_score() {
    let (scans, gt) = office();
    let grid = map_of(&scans, &gt);
    let truth = gt[30].pose;
    let guess = Pose2::new(truth.x + 0.2, truth.y, truth.theta + 0.1);
    let strict = BranchAndBoundMatcher::new(BranchAndBoundParams {
        min_score: 0.9,
        linear_search_window: 0.5,
        ..Default::default()
    })
    .unwrap();
    let r = strict
        .match_scan(&scans[30].view(), &grid.view(), &guess, &CTX)
        .unwrap();
    assert_eq!(r.pose, guess);
    assert_eq!(r.score, r.initial_score);
    assert!(r.initial_score > 0.1 && r.initial_score < 0.9, "{r:?}");
    assert!(r.evaluations > 0);
    // An empty map: nothing to search, the guess at the unknown probability.
    let empty = TiledGrid::new(0.05, vec![0.5]);
    let m = BranchAndBoundMatcher::new(BranchAndBoundParams::default()).unwrap();
    let r = m
        .match_scan(&scans[30].view(), &empty.view(), &guess, &CTX)
        .unwrap();
    assert_eq!((r.pose, r.evaluations), (guess, 0));
    assert!((r.score - 0.1).abs() < 1e-6, "{r:?}");
}

#[test]
fn the_same_input_gives_the_same_answer_bit_for_bit() {
    let (scans, gt) = office();
    let grid = map_of(&scans, &gt);
    let (k, _, guess) = far_guesses(&gt)[3];
    let bits = |r: &MatchResult| {
        [r.pose.x, r.pose.y, r.pose.theta, r.score, r.initial_score].map(f64::to_bits)
    };
    let a = BranchAndBoundMatcher::new(BranchAndBoundParams::default()).unwrap();
    let b = BranchAndBoundMatcher::new(BranchAndBoundParams::default()).unwrap();
    let first = a
        .match_scan(&scans[k].view(), &grid.view(), &guess, &CTX)
        .unwrap();
    for m in [&a, &b] {
        let again = m
            .match_scan(&scans[k].view(), &grid.view(), &guess, &CTX)
            .unwrap();
        assert_eq!(bits(&first), bits(&again));
        assert_eq!(first.evaluations, again.evaluations);
    }
}

#[test]
fn matches_the_points_least_squares_matches() {
    let (scans, _) = office();
    let bnb = BranchAndBoundMatcher::new(BranchAndBoundParams {
        max_range: 8.0,
        ..Default::default()
    })
    .unwrap();
    let lsq = LeastSquaresMatcher::new(LeastSquaresParams {
        max_range: 8.0,
        ..Default::default()
    })
    .unwrap();
    for k in [0usize, 40] {
        let s = scans[k].view();
        assert!(!bnb.points(&s).is_empty());
        assert_eq!(bnb.points(&s), lsq.points(&s));
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    assert!(
        BranchAndBoundMatcher::new(BranchAndBoundParams {
            min_range: 5.0,
            max_range: 1.0,
            ..Default::default()
        })
        .is_err()
    );
    let m = BranchAndBoundMatcher::new(BranchAndBoundParams::default()).unwrap();
    let g = TiledGrid::new(0.05, vec![0.5]);
    let s = Scan::default();
    for bad in [
        Pose2::new(f64::NAN, 0.0, 0.0),
        Pose2::new(0.0, f64::INFINITY, 0.0),
        Pose2::new(0.0, 0.0, f64::NAN),
    ] {
        let e = m.match_scan(&s.view(), &g.view(), &bad, &CTX).unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
    }
    // A scan without points: the guess.
    let r = m
        .match_scan(&s.view(), &g.view(), &Pose2::IDENTITY, &CTX)
        .unwrap();
    assert_eq!((r.pose, r.evaluations), (Pose2::IDENTITY, 0));
    let f = &plugins()[0];
    let info = f.info();
    assert_eq!(info.name, "branch_and_bound");
    assert!(matches!(
        f.create(&ParamValues::defaults(&info.params), 0).unwrap(),
        Stage::ScanMatcher(_)
    ));
}
