use super::*;
use slam_core::grid::{TILE_SIDE, TileKey, TiledGrid};
use slam_core::params::{ParamValues, Params};
use slam_core::scan::{Beam, Scan};

const RES: f64 = 0.05;
/// Half-width of the walls' occupancy ramp, metres (tinySLAM's maps carry a V profile too).
const RAMP: f64 = 0.25;
const RANGE_MAX: f32 = 30.0;

/// An axis-aligned rectangle (x0, y0, x1, y1).
type Rect = (f64, f64, f64, f64);
const ROOM: Rect = (-4.0, -3.0, 5.0, 4.0);
const PILLAR: Rect = (1.0, 1.0, 1.6, 1.4);

/// Distance from a point to a rectangle's boundary, inside or outside.
fn boundary_distance((x0, y0, x1, y1): Rect, x: f64, y: f64) -> f64 {
    if x > x0 && x < x1 && y > y0 && y < y1 {
        (x - x0).min(x1 - x).min(y - y0).min(y1 - y)
    } else {
        let dx = (x0 - x).max(0.0).max(x - x1);
        let dy = (y0 - y).max(0.0).max(y - y1);
        dx.hypot(dy)
    }
}

/// Where the room stands in the world. Turned against the grid, so that the hits along a wall
/// fall at every offset inside their cells and the score has a sharp peak rather than a
/// cell-wide plateau.
const ROOM_FRAME: Pose2 = Pose2::new(0.13, -0.07, 0.3);

/// The room as a grid: occupancy 1 on the walls and the pillar, falling linearly to 0 at
/// `RAMP` from them, free inside, unknown (0.5) well outside.
fn room_grid() -> TiledGrid {
    let mut g = TiledGrid::new(RES, vec![0.5]);
    // World bounding box of the room, with a margin.
    let corners = [
        (ROOM.0, ROOM.1),
        (ROOM.2, ROOM.1),
        (ROOM.0, ROOM.3),
        (ROOM.2, ROOM.3),
    ]
    .map(|(x, y)| ROOM_FRAME.transform_point(x, y));
    let min_x = corners.iter().map(|c| c.0).fold(f64::INFINITY, f64::min) - 0.5;
    let min_y = corners.iter().map(|c| c.1).fold(f64::INFINITY, f64::min) - 0.5;
    let max_x = corners
        .iter()
        .map(|c| c.0)
        .fold(f64::NEG_INFINITY, f64::max)
        + 0.5;
    let max_y = corners
        .iter()
        .map(|c| c.1)
        .fold(f64::NEG_INFINITY, f64::max)
        + 0.5;
    let (lo_x, lo_y) = ((min_x / RES).floor() as i32, (min_y / RES).floor() as i32);
    let (hi_x, hi_y) = ((max_x / RES).ceil() as i32, (max_y / RES).ceil() as i32);
    let to_room = ROOM_FRAME.inverse();
    let mut keys = Vec::new();
    for ty in lo_y.div_euclid(TILE_SIDE)..=hi_y.div_euclid(TILE_SIDE) {
        for tx in lo_x.div_euclid(TILE_SIDE)..=hi_x.div_euclid(TILE_SIDE) {
            keys.push(TileKey { tx, ty });
        }
    }
    let mut v = g.view_mut(&keys);
    for iy in lo_y..hi_y {
        for ix in lo_x..hi_x {
            let (x, y) = to_room.transform_point((ix as f64 + 0.5) * RES, (iy as f64 + 0.5) * RES);
            let inside = boundary_distance(ROOM, x, y) < RAMP
                || (x > ROOM.0 && x < ROOM.2 && y > ROOM.1 && y < ROOM.3);
            if !inside {
                continue;
            }
            let d = boundary_distance(ROOM, x, y).min(boundary_distance(PILLAR, x, y));
            v.cell_mut(ix, iy).unwrap()[0] = (1.0 - d / RAMP).max(0.0) as f32;
        }
    }
    g
}

/// Distance along a ray from world (ox, oy) in world direction (dx, dy) to the first wall or
/// pillar side.
fn cast(ox: f64, oy: f64, dx: f64, dy: f64) -> f64 {
    let to_room = ROOM_FRAME.inverse();
    let (ox, oy) = to_room.transform_point(ox, oy);
    let (s, c) = to_room.theta.sin_cos();
    let (dx, dy) = (c * dx - s * dy, s * dx + c * dy);
    let mut best = f64::INFINITY;
    // Segments as (fixed coordinate, is vertical, from, to).
    let mut sides = Vec::new();
    for r in [ROOM, PILLAR] {
        sides.push((r.0, true, r.1, r.3));
        sides.push((r.2, true, r.1, r.3));
        sides.push((r.1, false, r.0, r.2));
        sides.push((r.3, false, r.0, r.2));
    }
    for (c, vertical, a, b) in sides {
        let (o, d, o2, d2) = if vertical {
            (ox, dx, oy, dy)
        } else {
            (oy, dy, ox, dx)
        };
        if d.abs() < 1e-12 {
            continue;
        }
        let t = (c - o) / d;
        let u = o2 + t * d2;
        if t > 1e-9 && u >= a && u <= b {
            best = best.min(t);
        }
    }
    best
}

const TRUTH: Pose2 = Pose2::new(0.4, -0.3, 0.35);

/// A 270° scan of 361 beams from a laser 0.15 m ahead of the base, plus no-returns.
fn room_scan(pose: &Pose2) -> Scan {
    let mut s = Scan {
        stamp: 0.0,
        index: 0,
        origin_x: 0.15,
        origin_y: 0.0,
        range_max: RANGE_MAX,
        beams: Vec::new(),
    };
    let (ox, oy) = s.view().origin_in_world(pose);
    for i in 0..361 {
        let a = (-135.0 + 0.75 * i as f64).to_radians();
        let (wdx, wdy) = ((pose.theta + a).cos(), (pose.theta + a).sin());
        let t = cast(ox, oy, wdx, wdy);
        let hit = t < RANGE_MAX as f64;
        s.beams.push(Beam {
            dir_x: a.cos() as f32,
            dir_y: a.sin() as f32,
            range: if hit { t as f32 } else { RANGE_MAX },
            hit,
        });
    }
    // No-returns pointing anywhere: they must not move the score.
    for i in 0..20 {
        let a = i as f64 * 0.3;
        s.beams.push(Beam {
            dir_x: a.cos() as f32,
            dir_y: a.sin() as f32,
            range: RANGE_MAX,
            hit: false,
        });
    }
    s
}

fn matcher(seed: u64) -> MonteCarloMatcher {
    MonteCarloMatcher::new(MonteCarloParams::default(), seed).unwrap()
}

fn ctx(step: u64) -> MatchContext {
    MatchContext {
        step,
        hypothesis: 0,
    }
}

#[test]
fn the_true_pose_scores_best() {
    let g = room_grid();
    let s = room_scan(&TRUTH);
    let m = matcher(1);
    let pts = m.score_points(&s.view());
    assert_eq!(pts.len(), 361, "all hits and no no-returns");
    let at_truth = mean_occupancy(&pts, &g.view(), &TRUTH);
    assert!(at_truth > 0.9, "{at_truth}");
    for off in [
        Pose2::new(0.03, 0.0, 0.0),
        Pose2::new(0.0, -0.03, 0.0),
        Pose2::new(0.0, 0.0, 0.02),
    ] {
        let p = Pose2::new(TRUTH.x + off.x, TRUTH.y + off.y, TRUTH.theta + off.theta);
        assert!(mean_occupancy(&pts, &g.view(), &p) < at_truth);
    }
}

#[test]
fn recovers_the_true_pose_from_perturbed_guesses() {
    let g = room_grid();
    let s = room_scan(&TRUTH);
    let m = matcher(42);
    let offsets = [
        (0.15, 0.0, 0.1),
        (-0.1, 0.11, -0.1),
        (0.0, -0.15, 0.1),
        (0.106, 0.106, -0.1),
        (-0.15, -0.05, 0.05),
    ];
    for (i, &(dx, dy, dt)) in offsets.iter().enumerate() {
        let guess = Pose2::new(TRUTH.x + dx, TRUTH.y + dy, TRUTH.theta + dt);
        let r = m
            .match_scan(&s.view(), &g.view(), &guess, &ctx(i as u64))
            .unwrap();
        let (ex, ey, et) = (
            r.pose.x - TRUTH.x,
            r.pose.y - TRUTH.y,
            normalize_angle(r.pose.theta - TRUTH.theta),
        );
        assert!(
            ex.abs() < 0.02 && ey.abs() < 0.02 && et.abs() < 1f64.to_radians(),
            "guess {i}: error ({ex:.4}, {ey:.4}, {:.3}°), score {} from {}",
            et.to_degrees(),
            r.score,
            r.initial_score
        );
        assert!(r.score >= r.initial_score);
        assert!(
            r.evaluations > 1000,
            "tinySLAM stops after 1000 failures: {}",
            r.evaluations
        );
        assert_eq!(r.log_likelihood, 0.0);
    }
}

#[test]
fn score_never_drops_below_the_guess() {
    let g = room_grid();
    let s = room_scan(&TRUTH);
    let quick = MonteCarloParams {
        max_failures: 60,
        ..Default::default()
    };
    let sc = MonteCarloParams {
        variant: "slam_constructor".into(),
        max_failures: 20,
        max_attempts: 100,
        ..Default::default()
    };
    for params in [quick, sc] {
        let m = MonteCarloMatcher::new(params, 7).unwrap();
        for step in 0..30u64 {
            let k = step as f64;
            let guess = Pose2::new(
                TRUTH.x + 0.3 * (k * 0.7).sin(),
                TRUTH.y + 0.3 * (k * 1.3).cos(),
                TRUTH.theta + 0.3 * (k * 0.4).sin(),
            );
            let r = m
                .match_scan(&s.view(), &g.view(), &guess, &ctx(step))
                .unwrap();
            assert!(
                r.score >= r.initial_score,
                "step {step}: {} < {}",
                r.score,
                r.initial_score
            );
            assert_eq!(
                r.initial_score,
                mean_occupancy(&m.score_points(&s.view()), &g.view(), &guess)
            );
            assert_eq!(
                r.score,
                mean_occupancy(&m.score_points(&s.view()), &g.view(), &r.pose)
            );
        }
    }
}

#[test]
fn slam_constructor_variant_stops_at_the_attempt_limit_and_improves() {
    let g = room_grid();
    let s = room_scan(&TRUTH);
    let params = MonteCarloParams {
        variant: "slam_constructor".into(),
        sigma_xy: 0.2,
        sigma_theta: 0.1,
        max_failures: 20,
        max_attempts: 100,
        ..Default::default()
    };
    let m = MonteCarloMatcher::new(params, 3).unwrap();
    let guess = Pose2::new(TRUTH.x + 0.1, TRUTH.y - 0.05, TRUTH.theta + 0.05);
    let r = m.match_scan(&s.view(), &g.view(), &guess, &ctx(0)).unwrap();
    assert!(r.evaluations <= 101, "{}", r.evaluations);
    assert!(r.score > r.initial_score);
}

#[test]
fn bit_identical_per_seed_and_context_and_different_otherwise() {
    let g = room_grid();
    let s = room_scan(&TRUTH);
    let guess = Pose2::new(TRUTH.x + 0.12, TRUTH.y - 0.08, TRUTH.theta + 0.07);
    // The view, unlike the grid, may be shared with another thread.
    let view = g.view();
    let run = |seed: u64, c: MatchContext| {
        matcher(seed)
            .match_scan(&s.view(), &view, &guess, &c)
            .unwrap()
    };
    let a = run(5, ctx(3));
    let b = run(5, ctx(3));
    assert_eq!(a, b);
    assert_eq!(
        (
            a.pose.x.to_bits(),
            a.pose.y.to_bits(),
            a.pose.theta.to_bits()
        ),
        (
            b.pose.x.to_bits(),
            b.pose.y.to_bits(),
            b.pose.theta.to_bits()
        )
    );
    // Another thread gets the same answer.
    let c = std::thread::scope(|sc| sc.spawn(|| run(5, ctx(3))).join().unwrap());
    assert_eq!(a, c);
    for other in [
        run(5, ctx(4)),
        run(6, ctx(3)),
        run(
            5,
            MatchContext {
                step: 3,
                hypothesis: 1,
            },
        ),
    ] {
        assert!(
            other.pose != a.pose || other.evaluations != a.evaluations,
            "a different stream took the same path"
        );
    }
}

#[test]
fn filters_no_returns_and_ranges() {
    let beams = vec![
        Beam {
            dir_x: 1.0,
            dir_y: 0.0,
            range: 0.25,
            hit: true,
        },
        Beam {
            dir_x: 1.0,
            dir_y: 0.0,
            range: 2.0,
            hit: true,
        },
        Beam {
            dir_x: 0.0,
            dir_y: 1.0,
            range: 9.0,
            hit: true,
        },
        Beam {
            dir_x: 0.0,
            dir_y: 1.0,
            range: 10.0,
            hit: false,
        },
    ];
    let s = Scan {
        stamp: 0.0,
        index: 0,
        origin_x: 0.5,
        origin_y: 0.0,
        range_max: 10.0,
        beams,
    };
    let all = MonteCarloMatcher::new(
        MonteCarloParams {
            min_range: 0.0,
            ..Default::default()
        },
        0,
    )
    .unwrap();
    assert_eq!(
        all.score_points(&s.view()),
        [(0.75, 0.0), (2.5, 0.0), (0.5, 9.0)]
    );
    assert_eq!(
        matcher(0).score_points(&s.view()).len(),
        2,
        "tinySLAM drops hits within hole_width/2"
    );
    let near = MonteCarloMatcher::new(
        MonteCarloParams {
            max_range: 5.0,
            ..Default::default()
        },
        0,
    )
    .unwrap();
    assert_eq!(near.score_points(&s.view()), [(2.5, 0.0)]);
}

#[test]
fn degenerate_inputs_keep_the_guess() {
    let g = room_grid();
    let guess = Pose2::new(1.0, 1.0, 1.0);
    let empty = Scan {
        range_max: 10.0,
        ..Default::default()
    };
    let r = matcher(0)
        .match_scan(&empty.view(), &g.view(), &guess, &ctx(0))
        .unwrap();
    assert_eq!((r.pose, r.evaluations), (guess, 0));
    // BreezySLAM: a zero iteration budget must not loop.
    let none = MonteCarloMatcher::new(
        MonteCarloParams {
            max_failures: 0,
            ..Default::default()
        },
        0,
    )
    .unwrap();
    let r = none
        .match_scan(&room_scan(&TRUTH).view(), &g.view(), &guess, &ctx(0))
        .unwrap();
    assert_eq!(
        (r.pose, r.evaluations, r.score),
        (guess, 1, r.initial_score)
    );
    assert!(
        matcher(0)
            .match_scan(
                &empty.view(),
                &g.view(),
                &Pose2::new(f64::NAN, 0.0, 0.0),
                &ctx(0)
            )
            .is_err()
    );
}

#[test]
fn factory_builds_the_matcher_and_documents_defaults() {
    let f = &plugins()[0];
    let info = f.info();
    assert_eq!(
        (info.kind, info.name.as_str()),
        (StageKind::ScanMatcher, "monte_carlo")
    );
    assert!(info.params.iter().all(|s| !s.doc.is_empty()));
    assert!(matches!(
        f.create(&ParamValues::defaults(&info.params), 9).unwrap(),
        Stage::ScanMatcher(_)
    ));
    let d = MonteCarloParams::default();
    assert_eq!(
        (d.sigma_xy, d.max_failures, d.variant.as_str()),
        (0.1, 1000, "tinyslam")
    );
    assert!((d.sigma_theta - 0.349_065_850_398_865_9).abs() < 1e-15);
    let specs = MonteCarloParams::specs();
    assert!(ParamValues::from_toml_str("variant = \"hill\"", &specs).is_err());
}

#[test]
fn bilinear_scores_interpolate_between_cells_and_recover_the_pose() {
    let g = room_grid();
    let s = room_scan(&TRUTH);
    let params = MonteCarloParams {
        interpolation: "bilinear".into(),
        ..MonteCarloParams::default()
    };
    let m = MonteCarloMatcher::new(params, 7).unwrap();
    let pts = m.score_points(&s.view());
    let view = g.view();
    // A sub-cell shift changes the bilinear score continuously, but the nearest-cell score
    // only when a point crosses a cell boundary: over shifts of a tenth of a cell the
    // bilinear score takes (almost) as many values as there are shifts.
    let values: Vec<f64> = (0..10)
        .map(|k| {
            let p = Pose2::new(TRUTH.x + k as f64 * RES / 10.0, TRUTH.y, TRUTH.theta);
            mean_occupancy_with(&pts, &view, &p, true)
        })
        .collect();
    let distinct = values.windows(2).filter(|w| w[0] != w[1]).count();
    assert_eq!(distinct, 9, "{values:?}");
    let guess = Pose2::new(TRUTH.x + 0.12, TRUTH.y - 0.08, TRUTH.theta + 0.08);
    let r = m.match_scan(&s.view(), &view, &guess, &ctx(3)).unwrap();
    assert!(r.score >= r.initial_score);
    let (ex, ey) = (r.pose.x - TRUTH.x, r.pose.y - TRUTH.y);
    let et = normalize_angle(r.pose.theta - TRUTH.theta);
    assert!(
        ex.abs() < 0.02 && ey.abs() < 0.02 && et.abs() < 1f64.to_radians(),
        "error ({ex:.4}, {ey:.4}, {:.3}°)",
        et.to_degrees()
    );
    let specs = MonteCarloParams::specs();
    assert!(ParamValues::from_toml_str("interpolation = \"cubic\"", &specs).is_err());
}

/// The search as it was before the score was batched and rejected early (commit c42046e):
/// every candidate scored in full by `mean_occupancy_with`.
fn reference_search(
    m: &MonteCarloMatcher,
    pts: &[(f64, f64)],
    map: &GridView<'_>,
    guess: &Pose2,
    ctx: &MatchContext,
) -> (Pose2, f64, u32) {
    let p = m.params();
    let mut rng = rng::stream(m.seed, &[ctx.step, ctx.hypothesis as u64]);
    let score = |q: &Pose2| mean_occupancy_with(pts, map, q, false);
    let (mut sigma_xy, mut sigma_theta) = (p.sigma_xy, p.sigma_theta);
    let initial = score(guess);
    let (mut best, mut best_score) = (*guess, initial);
    let (mut centre, mut centre_score) = (*guess, initial);
    let (mut failures, mut attempts) = (0u32, 0u32);
    let third = p.max_failures / 3;
    while failures < p.max_failures && (p.max_attempts == 0 || attempts < p.max_attempts) {
        let around = match m.variant {
            Variant::TinySlam => centre,
            Variant::SlamConstructor => best,
        };
        let cand = Pose2::new(
            around.x + sigma_xy * rng::standard_normal(&mut rng),
            around.y + sigma_xy * rng::standard_normal(&mut rng),
            normalize_angle(around.theta + sigma_theta * rng::standard_normal(&mut rng)),
        );
        attempts += 1;
        let s = score(&cand);
        let improved = s > best_score;
        if improved {
            best = cand;
            best_score = s;
        } else {
            failures += 1;
        }
        match m.variant {
            Variant::TinySlam => {
                if failures > third && best_score > centre_score {
                    centre = best;
                    centre_score = best_score;
                    failures = 0;
                    sigma_xy *= 0.5;
                    sigma_theta *= 0.5;
                }
            }
            Variant::SlamConstructor => {
                if improved && failures > third {
                    failures = 0;
                    sigma_xy *= 0.5;
                    sigma_theta *= 0.5;
                }
            }
        }
    }
    (best, best_score, attempts + 1)
}

#[test]
fn the_early_rejected_score_is_the_full_score_bit_for_bit() {
    let g = room_grid();
    let s = room_scan(&TRUTH);
    let pts = matcher(1).score_points(&s.view());
    let fast = Points::new(&pts);
    let view = g.view();
    let occ = Occupancy::new(&view);
    let mut r = rng::stream(7, &[0]);
    let (mut rejected, mut kept) = (0, 0);
    for _ in 0..2000 {
        let q = Pose2::new(
            TRUTH.x + 0.3 * rng::standard_normal(&mut r),
            TRUTH.y + 0.3 * rng::standard_normal(&mut r),
            TRUTH.theta + 0.5 * rng::standard_normal(&mut r),
        );
        let full = mean_occupancy(&pts, &g.view(), &q);
        let all = fast.mean_occupancy_above(&occ, &q, f64::NEG_INFINITY);
        assert_eq!(all.map(f64::to_bits), Some(full.to_bits()), "{q:?}");
        // Against a bar near the score, as the search sets it: a rejection only when the
        // full score would not have beaten it, and the same score otherwise.
        let beat = full + 0.1 * rng::standard_normal(&mut r);
        // Batched with three other poses, it is the same again.
        let others = [0.1, -0.2, 0.3].map(|d| Pose2::new(q.x + d, q.y - d, q.theta + d));
        let batch = fast.scores_above(&occ, &[others[0], q, others[1], others[2]], beat);
        let single = fast.mean_occupancy_above(&occ, &q, beat);
        assert_eq!(batch[1].map(f64::to_bits), single.map(f64::to_bits));
        match single {
            None => {
                assert!(full <= beat, "rejected {full} against {beat}");
                rejected += 1;
            }
            Some(v) => {
                assert_eq!(v.to_bits(), full.to_bits());
                kept += 1;
            }
        }
    }
    assert!(
        rejected > 100 && kept > 100,
        "{rejected} rejected, {kept} kept"
    );
}

#[test]
fn the_search_takes_the_reference_path_bit_for_bit() {
    let g = room_grid();
    let s = room_scan(&TRUTH);
    for variant in ["tinyslam", "slam_constructor"] {
        let m = MonteCarloMatcher::new(
            MonteCarloParams {
                variant: variant.into(),
                max_attempts: if variant == "tinyslam" { 0 } else { 400 },
                ..MonteCarloParams::default()
            },
            3,
        )
        .unwrap();
        let pts = m.score_points(&s.view());
        for step in 0..6u64 {
            let guess = Pose2::new(
                TRUTH.x + 0.02 * step as f64,
                TRUTH.y - 0.1,
                TRUTH.theta + 0.05,
            );
            let c = ctx(step);
            let r = m.match_scan(&s.view(), &g.view(), &guess, &c).unwrap();
            let (pose, score, evaluations) = reference_search(&m, &pts, &g.view(), &guess, &c);
            assert_eq!(
                (
                    r.pose.x.to_bits(),
                    r.pose.y.to_bits(),
                    r.pose.theta.to_bits()
                ),
                (pose.x.to_bits(), pose.y.to_bits(), pose.theta.to_bits()),
                "{variant}, step {step}"
            );
            assert_eq!(r.score.to_bits(), score.to_bits());
            assert_eq!(r.evaluations, evaluations);
        }
    }
}

#[test]
fn a_map_of_several_layers_scores_as_the_reference_too() {
    // The room's occupancy in layer 0 of a two-layer grid, the other layer holding what
    // a hit/visit cell model might: the score reads layer 0 only.
    let one = room_grid();
    let mut two = TiledGrid::new(RES, vec![0.5, 0.0]);
    let keys: Vec<TileKey> = one.view().written_tiles().map(|(k, _)| k).collect();
    {
        let mut v = two.view_mut(&keys);
        for k in &keys {
            for iy in k.ty * TILE_SIDE..(k.ty + 1) * TILE_SIDE {
                for ix in k.tx * TILE_SIDE..(k.tx + 1) * TILE_SIDE {
                    let cell = v.cell_mut(ix, iy).unwrap();
                    cell[0] = one.view().occupancy(ix, iy);
                    cell[1] = 7.0;
                }
            }
        }
    }
    let s = room_scan(&TRUTH);
    let pts = matcher(1).score_points(&s.view());
    let fast = Points::new(&pts);
    let view = two.view();
    let occ = Occupancy::new(&view);
    let mut r = rng::stream(11, &[0]);
    for _ in 0..300 {
        let q = Pose2::new(
            TRUTH.x + 0.5 * rng::standard_normal(&mut r),
            TRUTH.y + 0.5 * rng::standard_normal(&mut r),
            TRUTH.theta + rng::standard_normal(&mut r),
        );
        let full = mean_occupancy(&pts, &view, &q);
        assert_eq!(
            full.to_bits(),
            mean_occupancy(&pts, &one.view(), &q).to_bits()
        );
        let fast = fast.mean_occupancy_above(&occ, &q, f64::NEG_INFINITY);
        assert_eq!(fast.map(f64::to_bits), Some(full.to_bits()), "{q:?}");
    }
}

#[test]
fn seeking_the_stream_gives_each_candidate_its_draws() {
    // Candidate k's triple, drawn in sequence, is what a seek to its words draws: across the
    // stream's block boundaries (16 words) and its buffer's (64 words) too.
    let s = rng::stream(5, &[9, 0]);
    let mut seq = s.clone();
    let triples: Vec<[u64; 3]> = (0..200)
        .map(|_| [(); 3].map(|_| rng::standard_normal(&mut seq).to_bits()))
        .collect();
    for k in [0usize, 1, 3, 5, 16, 63, 64, 150, 199] {
        let mut r = s.clone();
        r.set_word_pos(k as u128 * WORDS_PER_CANDIDATE);
        let z = [(); 3].map(|_| rng::standard_normal(&mut r).to_bits());
        assert_eq!(z, triples[k], "candidate {k}");
    }
}

#[test]
fn the_search_is_the_same_for_any_batch_and_thread_count() {
    // Batches of every size, scored on one thread or two, on the calling thread or not: the
    // pose, the score and the candidate count of the reference search, bit for bit.
    let g = room_grid();
    let s = room_scan(&TRUTH);
    let pools: Vec<rayon::ThreadPool> = [1, 2]
        .map(|n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
        })
        .into();
    for variant in ["tinyslam", "slam_constructor"] {
        let base = MonteCarloMatcher::new(
            MonteCarloParams {
                variant: variant.into(),
                max_attempts: if variant == "tinyslam" { 0 } else { 400 },
                max_failures: if variant == "tinyslam" { 1000 } else { 200 },
                ..MonteCarloParams::default()
            },
            11,
        )
        .unwrap();
        let pts = base.score_points(&s.view());
        for step in 0..4u64 {
            let guess = Pose2::new(
                TRUTH.x - 0.03 * step as f64,
                TRUTH.y + 0.08,
                TRUTH.theta - 0.04,
            );
            let c = ctx(step);
            let (pose, score, evaluations) = reference_search(&base, &pts, &g.view(), &guess, &c);
            let want = (pose.x.to_bits(), pose.y.to_bits(), pose.theta.to_bits());
            // Several batches of either rule, so that their cuts are tested.
            let least = if variant == "tinyslam" {
                4 * BATCH
            } else {
                4 * BATCH_SLAM_CONSTRUCTOR
            };
            assert!(
                evaluations as usize > least,
                "{variant}: {evaluations} candidates only"
            );
            for (batch, parallel) in [
                (1, false),
                (7, true),
                (64, true),
                (BATCH, false),
                (BATCH, true),
                (1000, true),
            ] {
                let m = base.clone().with_batches(batch, parallel);
                for (threads, pool) in [1, 2].iter().zip(&pools) {
                    let r = pool
                        .install(|| m.match_scan(&s.view(), &g.view(), &guess, &c))
                        .unwrap();
                    let got = (
                        r.pose.x.to_bits(),
                        r.pose.y.to_bits(),
                        r.pose.theta.to_bits(),
                    );
                    let at = format!(
                        "{variant}, step {step}, batch {batch}, parallel {parallel}, {threads} threads"
                    );
                    assert_eq!(got, want, "{at}");
                    assert_eq!(r.score.to_bits(), score.to_bits(), "{at}");
                    assert_eq!(r.evaluations, evaluations, "{at}");
                }
            }
        }
    }
}
