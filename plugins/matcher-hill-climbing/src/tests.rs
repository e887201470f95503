use super::*;
use cells_hit_mean::{HitMean, HitMeanParams};
use slam_core::grid::TiledGrid;
use slam_core::scan::{Beam, Scan};
use slam_core::stages::CellModel;

/// A scan of a 6 m × 4 m room with a pillar, taken at `pose`, by ray casting.
fn room_scan(pose: &Pose2) -> Scan {
    let walls = [
        ((-3.0, -2.0), (3.0, -2.0)),
        ((3.0, -2.0), (3.0, 2.0)),
        ((3.0, 2.0), (-3.0, 2.0)),
        ((-3.0, 2.0), (-3.0, -2.0)),
        ((1.0, 0.5), (1.4, 0.5)),
        ((1.4, 0.5), (1.4, 0.9)),
        ((1.4, 0.9), (1.0, 0.9)),
        ((1.0, 0.9), (1.0, 0.5)),
    ];
    let beams = (0..360)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 360.0;
            let (wa_s, wa_c) = (pose.theta + a).sin_cos();
            let mut best = f64::INFINITY;
            for &((x1, y1), (x2, y2)) in &walls {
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
    let cells = HitMean::new(HitMeanParams::default());
    let mut g = TiledGrid::new(0.05, cells.layout().defaults);
    for p in poses {
        let s = room_scan(p);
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

#[test]
fn converges_from_a_perturbed_start() {
    let map = room_map(&[Pose2::new(0.0, 0.0, 0.0), Pose2::new(-1.0, -0.5, 0.3)]);
    let truth = Pose2::new(-0.4, 0.2, 0.1);
    let scan = room_scan(&truth);
    let m = HillClimbMatcher::new(HillClimbParams::default());
    for (dx, dy, dt) in [(0.08, -0.06, 0.05), (-0.1, 0.0, -0.06), (0.0, 0.1, 0.0)] {
        let guess = Pose2::new(truth.x + dx, truth.y + dy, truth.theta + dt);
        let r = m
            .match_scan(&scan.view(), &map.view(), &guess, &CTX)
            .unwrap();
        let err = ((r.pose.x - truth.x).powi(2) + (r.pose.y - truth.y).powi(2)).sqrt();
        assert!(
            err < 0.02 && normalize_angle(r.pose.theta - truth.theta).abs() < 0.01,
            "from {guess:?}: {:?}",
            r.pose
        );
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
    let r = m
        .match_scan(&scan.view(), &map.view(), &guess, &CTX)
        .unwrap();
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
