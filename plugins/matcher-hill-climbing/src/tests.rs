use super::*;
use cells_hit_mean::{HitMean, HitMeanParams};
use slam_core::grid::TiledGrid;
use slam_core::scan::{Beam, Scan};
use slam_core::stages::CellModel;

type Segment = ((f64, f64), (f64, f64));

/// The four walls of a 6 m × 4 m room.
const ROOM: [Segment; 4] = [
    ((-3.0, -2.0), (3.0, -2.0)),
    ((3.0, -2.0), (3.0, 2.0)),
    ((3.0, 2.0), (-3.0, 2.0)),
    ((-3.0, 2.0), (-3.0, -2.0)),
];

/// The four sides of a square pillar with its lower left corner at (x, y).
fn pillar(x: f64, y: f64, side: f64) -> [Segment; 4] {
    let (x2, y2) = (x + side, y + side);
    [
        ((x, y), (x2, y)),
        ((x2, y), (x2, y2)),
        ((x2, y2), (x, y2)),
        ((x, y2), (x, y)),
    ]
}

/// A scan of the room with one pillar, taken at `pose`, by ray casting.
fn room_scan(pose: &Pose2) -> Scan {
    let walls: Vec<Segment> = ROOM.into_iter().chain(pillar(1.0, 0.5, 0.4)).collect();
    cast(&walls, pose)
}

/// A scan of `walls` taken at `pose`, 360 beams, by ray casting.
fn cast(walls: &[Segment], pose: &Pose2) -> Scan {
    let beams = (0..360)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 360.0;
            let (wa_s, wa_c) = (pose.theta + a).sin_cos();
            let mut best = f64::INFINITY;
            for &((x1, y1), (x2, y2)) in walls {
                // Ray (pose + t·d) against segment (p1 + u·(p2 − p1)).
                let (ex, ey) = (x2 - x1, y2 - y1);
                let den = wa_c * ey - wa_s * ex;
                if den.abs() < 1e-12 {
                    continue;
                }
                let (qx, qy) = (x1 - pose.x, y1 - pose.y);
                let t = (qx * ey - qy * ex) / den;
                let u = (qx * wa_s - qy * wa_c) / den;
                if t > 0.0 && (0.0..=1.0).contains(&u) {
                    best = best.min(t);
                }
            }
            Beam {
                dir_x: a.cos() as f32,
                dir_y: a.sin() as f32,
                range: best as f32,
                hit: true,
            }
        })
        .collect();
    Scan {
        stamp: 0.0,
        index: 0,
        origin_x: 0.0,
        origin_y: 0.0,
        range_max: 30.0,
        beams,
    }
}

fn room_map(poses: &[Pose2]) -> TiledGrid {
    let scans: Vec<(Scan, Pose2)> = poses.iter().map(|p| (room_scan(p), *p)).collect();
    map_of(&scans)
}

/// The map the `hit_mean` cell model builds of scans taken at known poses.
fn map_of(scans: &[(Scan, Pose2)]) -> TiledGrid {
    let cells = HitMean::new(HitMeanParams::default());
    let mut g = TiledGrid::new(0.05, cells.layout().defaults);
    for (s, p) in scans {
        let fp = cells.footprint(&s.view(), p, 0.05);
        cells
            .integrate(&mut g.view_mut(&fp), &s.view(), p, 1.0)
            .unwrap();
    }
    g
}

const CTX: MatchContext = MatchContext {
    step: 0,
    hypothesis: 0,
};

/// `m`'s match of `scan` on `map` from `guess`.
fn matched(m: &HillClimbMatcher, scan: &Scan, map: &TiledGrid, guess: &Pose2) -> MatchResult {
    m.match_scan(&scan.view(), &map.view(), guess, &CTX)
        .unwrap()
}

/// Within 2 cm and 0.01 rad of `truth`.
fn near(pose: &Pose2, truth: &Pose2) -> bool {
    let err = ((pose.x - truth.x).powi(2) + (pose.y - truth.y).powi(2)).sqrt();
    err < 0.02 && normalize_angle(pose.theta - truth.theta).abs() < 0.01
}

#[test]
fn converges_from_a_perturbed_start() {
    let map = room_map(&[Pose2::new(0.0, 0.0, 0.0), Pose2::new(-1.0, -0.5, 0.3)]);
    let truth = Pose2::new(-0.4, 0.2, 0.1);
    let scan = room_scan(&truth);
    let m = HillClimbMatcher::new(HillClimbParams::default());
    for (dx, dy, dt) in [(0.08, -0.06, 0.05), (-0.1, 0.0, -0.06), (0.0, 0.1, 0.0)] {
        let guess = Pose2::new(truth.x + dx, truth.y + dy, truth.theta + dt);
        let r = matched(&m, &scan, &map, &guess);
        assert!(near(&r.pose, &truth), "from {guess:?}: {:?}", r.pose);
        assert!(r.score > r.initial_score && r.evaluations > 6);
        // The likelihood at the corrected pose is higher than at the guess.
        let at_guess = m.evaluate_pose(&scan.view(), &map.view(), &guess);
        assert!(r.log_likelihood > at_guess.log_likelihood);
    }
}

#[test]
fn the_perfect_pose_scores_near_the_number_of_beams() {
    let truth = Pose2::new(0.3, -0.2, 0.0);
    let map = room_map(&[truth]);
    let scan = room_scan(&truth);
    let m = HillClimbMatcher::new(HillClimbParams::default());
    let e = m.evaluate_pose(&scan.view(), &map.view(), &truth);
    // Every beam finds its own mean hit (d = 0) except where float rounding lands the end
    // point in a neighbouring cell: still near.
    assert!(e.matched_beams >= 350, "{e:?}");
    assert!(e.score > 340.0, "{e:?}");
    assert!(e.log_likelihood > -5.0, "{e:?}");
}

#[test]
fn an_empty_map_keeps_the_guess_with_the_null_likelihood() {
    let cells = HitMean::new(HitMeanParams::default());
    let map = TiledGrid::new(0.05, cells.layout().defaults);
    let scan = room_scan(&Pose2::IDENTITY);
    let m = HillClimbMatcher::new(HillClimbParams::default());
    let guess = Pose2::new(1.0, 2.0, 0.5);
    let r = matched(&m, &scan, &map, &guess);
    assert_eq!(r.pose, guess, "score 0 is not above min_score");
    assert!((r.log_likelihood - 360.0 * -0.5 / 0.075).abs() < 1e-9);
}

#[test]
fn lskip_and_max_urange_select_beams() {
    let truth = Pose2::IDENTITY;
    let map = room_map(&[truth]);
    let scan = room_scan(&truth);
    let skip = HillClimbMatcher::new(HillClimbParams {
        lskip: 1,
        ..Default::default()
    });
    let e = skip.evaluate_pose(&scan.view(), &map.view(), &truth);
    assert!(e.matched_beams <= 180 && e.matched_beams > 170, "{e:?}");
    let short = HillClimbMatcher::new(HillClimbParams {
        max_urange: 2.5,
        ..Default::default()
    });
    let e = short.evaluate_pose(&scan.view(), &map.view(), &truth);
    let short_beams = scan.beams.iter().filter(|b| b.range <= 2.5).count() as u32;
    assert!(e.matched_beams <= short_beams && e.matched_beams + 5 > short_beams);
}

#[test]
fn a_grid_without_the_hit_mean_layers_is_an_error() {
    let map = TiledGrid::new(0.05, vec![0.5]);
    let m = HillClimbMatcher::new(HillClimbParams::default());
    let scan = room_scan(&Pose2::IDENTITY);
    let err = m
        .match_scan(&scan.view(), &map.view(), &Pose2::IDENTITY, &CTX)
        .unwrap_err();
    assert!(err.to_string().contains("hit_mean"), "{err}");
    assert_eq!(
        m.required_layers(),
        ["hits", "visits", "hit_sum_x", "hit_sum_y"]
    );
}

/// The room with a dozen small pillars: a score with many local maxima in heading.
fn cluttered() -> Vec<Segment> {
    let mut walls = ROOM.to_vec();
    for (x, y) in [
        (-2.5, -1.5),
        (-1.7, 1.2),
        (-0.9, -0.8),
        (-0.2, 1.4),
        (0.6, -1.6),
        (1.2, 0.4),
        (2.1, -0.7),
        (2.4, 1.3),
        (-2.2, 0.1),
        (0.3, -0.2),
        (1.6, 1.6),
        (-1.1, -1.7),
    ] {
        walls.extend(pillar(x, y, 0.15));
    }
    walls
}

#[test]
fn recovery_finds_a_heading_the_climb_misses() {
    let walls = cluttered();
    let scans: Vec<(Scan, Pose2)> = [Pose2::new(0.0, 0.0, 0.0), Pose2::new(-1.0, -0.5, 0.3)]
        .into_iter()
        .map(|p| (cast(&walls, &p), p))
        .collect();
    let map = map_of(&scans);
    let truth = Pose2::new(-0.4, 0.2, 0.1);
    let scan = cast(&walls, &truth);
    let plain = HillClimbMatcher::new(HillClimbParams::default());
    let recovering = HillClimbMatcher::new(HillClimbParams {
        recovery_score_ratio: 0.5,
        recovery_rotation: 1.0,
        ..Default::default()
    });
    let beams = scan.beams.len() as f64;
    let guess_off = |dt: f64| Pose2::new(truth.x + 0.03, truth.y - 0.02, truth.theta + dt);
    // A guess 0.5–0.7 rad off: the climb settles on a wrong heading with few beams matched,
    // and the recovery's heading search brings it back.
    for dt in [0.5, 0.6, 0.7, -0.5, -0.6, -0.7] {
        let p = matched(&plain, &scan, &map, &guess_off(dt));
        assert!(
            normalize_angle(p.pose.theta - truth.theta).abs() > 0.1 && p.score < 0.5 * beams,
            "the plain climb from {dt} rad off found the heading: {p:?}"
        );
        let r = matched(&recovering, &scan, &map, &guess_off(dt));
        assert!(near(&r.pose, &truth), "recovery from {dt} rad off: {r:?}");
        assert!(r.score > 0.9 * beams && r.evaluations > p.evaluations);
    }
    // A climb that matches well is left alone, bit for bit.
    for dt in [0.2, -0.3] {
        let p = matched(&plain, &scan, &map, &guess_off(dt));
        let r = matched(&recovering, &scan, &map, &guess_off(dt));
        assert!(p.score > 0.5 * beams);
        assert_eq!(p, r);
    }
}
