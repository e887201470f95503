use super::*;
use slam_core::grid::{TILE_SIDE, TiledGrid};
use slam_core::params::ParamValues;
use slam_core::rng;
use slam_core::scan::Scan;

const RES: f64 = 0.05;

fn beam(angle: f64, range: f32, hit: bool) -> Beam {
    Beam {
        dir_x: angle.cos() as f32,
        dir_y: angle.sin() as f32,
        range,
        hit,
    }
}

fn scan(beams: Vec<Beam>, range_max: f32) -> Scan {
    Scan {
        stamp: 0.0,
        index: 0,
        origin_x: 0.0,
        origin_y: 0.0,
        range_max,
        beams,
    }
}

/// Beams from the origin at −30°…30° (1° apart) onto a wall at x = `wall`.
fn wall_scan(wall: f64) -> Scan {
    let beams = (-30..=30)
        .map(|d| {
            let a = (d as f64).to_radians();
            beam(a, (wall / a.cos()) as f32, true)
        })
        .collect();
    scan(beams, 20.0)
}

/// A random scan: hits and no-returns, ranges up to `max`.
fn random_scan(seed: u64, max: f32) -> (Scan, Pose2) {
    let mut r = rng::stream(seed, &[]);
    let n = 40 + (rng::uniform01(&mut r) * 60.0) as usize;
    let a0 = rng::uniform01(&mut r) * std::f64::consts::TAU;
    let beams = (0..n)
        .map(|i| {
            let a = a0 + i as f64 * 0.05;
            let hit = rng::uniform01(&mut r) < 0.8;
            let range = if hit {
                (0.1 + rng::uniform01(&mut r) * (max as f64 - 0.1)) as f32
            } else {
                max
            };
            beam(a, range, hit)
        })
        .collect();
    let mut s = scan(beams, max);
    s.origin_x = 0.1;
    s.origin_y = -0.05;
    let pose = Pose2::new(
        (rng::uniform01(&mut r) - 0.5) * 6.0,
        (rng::uniform01(&mut r) - 0.5) * 6.0,
        (rng::uniform01(&mut r) - 0.5) * 6.0,
    );
    (s, pose)
}

fn new_grid(model: &dyn CellModel) -> TiledGrid {
    TiledGrid::new(RES, model.layout().defaults)
}

fn insert(model: &dyn CellModel, grid: &mut TiledGrid, s: &Scan, pose: &Pose2, q: f32) {
    let fp = model.footprint(&s.view(), pose, grid.geometry().resolution);
    let mut v = grid.view_mut(&fp);
    model.integrate(&mut v, &s.view(), pose, q).unwrap();
}

/// Occupancy at a world point.
fn occ(grid: &TiledGrid, x: f64, y: f64) -> f32 {
    let (ix, iy) = grid.geometry().world_to_cell(x, y);
    grid.view().occupancy(ix, iy)
}

fn every_cell(grid: &TiledGrid, mut f: impl FnMut(i32, i32, &[f32])) {
    let v = grid.view();
    let Some((x0, y0, x1, y1)) = v.written_bounds() else {
        return;
    };
    for iy in y0..y1 {
        for ix in x0..x1 {
            if let Some(c) = v.cell(ix, iy) {
                f(ix, iy, c);
            }
        }
    }
}

fn models() -> Vec<Box<dyn CellModel>> {
    vec![
        Box::new(TinySlamBlend::new(BlendParams::default())),
        Box::new(MeanProbability::new(MeanParams::default())),
    ]
}

#[test]
fn occupancy_stays_in_the_unit_interval() {
    for model in models() {
        let mut g = new_grid(model.as_ref());
        for i in 0..150 {
            let (s, pose) = random_scan(i, 4.0);
            let q = [0.0, 0.3, 1.0, 0.6][i as usize % 4];
            insert(model.as_ref(), &mut g, &s, &pose, q);
        }
        let mut cells = 0;
        every_cell(&g, |_, _, c| {
            cells += 1;
            assert!((0.0..=1.0).contains(&c[0]), "occupancy {}", c[0]);
            assert!(c.iter().all(|v| v.is_finite() && *v >= 0.0));
        });
        assert!(cells > 10_000);
    }
}

#[test]
fn wall_converges_to_occupied_and_rays_to_free() {
    // The wall runs through the centres of cell column 60.
    let s = wall_scan(3.025);
    for model in models() {
        let mut g = new_grid(model.as_ref());
        for _ in 0..60 {
            insert(model.as_ref(), &mut g, &s, &Pose2::IDENTITY, 1.0);
        }
        let wall = occ(&g, 3.025, 0.0);
        let ray = occ(&g, 1.5, 0.0);
        assert!(wall > 0.9, "wall {wall}");
        assert!(ray < 0.05, "ray {ray}");
        // Elsewhere along the wall, too.
        assert!(occ(&g, 3.025, 1.0) > 0.9, "{}", occ(&g, 3.025, 1.0));
    }
}

#[test]
fn blend_draws_the_hole_width_v_profile() {
    let model = TinySlamBlend::new(BlendParams::default());
    let mut g = new_grid(&model);
    let s = wall_scan(3.025);
    // One insertion: cells just before the hit are already more occupied than mid-ray.
    insert(&model, &mut g, &s, &Pose2::IDENTITY, 1.0);
    assert!(occ(&g, 2.93, 0.0) > occ(&g, 1.5, 0.0));
    assert!(occ(&g, 3.025, 0.0) > occ(&g, 2.93, 0.0));
    // Converged, the map is the profile: 0 up to 0.3 m before the hit, 1 at it, 0.5 half-way.
    for _ in 0..80 {
        insert(&model, &mut g, &s, &Pose2::IDENTITY, 1.0);
    }
    let expect = |d: f64| (1.0 - d.abs() / 0.3).max(0.0);
    for &d in &[-0.6, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2] {
        let x = 3.025 + d;
        let got = occ(&g, x, 0.0) as f64;
        assert!(
            (got - expect(d)).abs() < 0.1,
            "at {d:+} m from the wall: {got}, expected {}",
            expect(d)
        );
    }
    // Past the extended ray nothing was observed.
    assert_eq!(occ(&g, 3.025 + 0.45, 0.0), 0.5);
    // Monotone ramp up to the wall.
    let ramp: Vec<f32> = (0..7)
        .map(|i| occ(&g, 2.725 + 0.05 * i as f64, 0.0))
        .collect();
    assert!(ramp.windows(2).all(|w| w[0] <= w[1]), "{ramp:?}");
}

#[test]
fn blend_drops_short_hits_and_blends_no_returns_at_a_quarter_rate() {
    let model = TinySlamBlend::new(BlendParams {
        no_return_range: 2.0,
        span: 1,
        ..Default::default()
    });
    let mut g = new_grid(&model);
    let short = scan(vec![beam(0.0, 0.25, true)], 10.0);
    assert!(
        model
            .footprint(&short.view(), &Pose2::IDENTITY, RES)
            .is_empty()
    );
    insert(&model, &mut g, &short, &Pose2::IDENTITY, 1.0);
    assert_eq!(g.allocated_tiles(), 0);

    let free = scan(vec![beam(std::f64::consts::FRAC_PI_2, 10.0, false)], 10.0);
    insert(&model, &mut g, &free, &Pose2::IDENTITY, 1.0);
    let a = 50.0 / 256.0 / 4.0;
    let expect = (0.5 * (1.0 - a)) as f32;
    // Ends at no_return_range + hole_width/2, all toward free.
    for y in [0.02, 1.0, 2.0, 2.27] {
        assert!(
            (occ(&g, 0.01, y) - expect).abs() < 1e-6,
            "at y = {y}: {}",
            occ(&g, 0.01, y)
        );
    }
    assert_eq!(occ(&g, 0.01, 2.33), 0.5);
}

#[test]
fn blend_rate_scales_with_insertion_quality() {
    let model = TinySlamBlend::new(BlendParams {
        span: 1,
        ..Default::default()
    });
    // One beam, so that every cell is blended once.
    let s = scan(vec![beam(0.0, 3.025, true)], 10.0);
    let mut g = new_grid(&model);
    insert(&model, &mut g, &s, &Pose2::IDENTITY, 0.0);
    every_cell(&g, |_, _, c| assert_eq!(c[0], 0.5));
    insert(&model, &mut g, &s, &Pose2::IDENTITY, 0.5);
    let a = 50.0 / 256.0 * 0.5;
    assert!((occ(&g, 1.5, 0.0) as f64 - 0.5 * (1.0 - a)).abs() < 1e-6);
    assert!((occ(&g, 3.025, 0.0) as f64 - (0.5 * (1.0 - a) + a)).abs() < 1e-6);
}

#[test]
fn mean_cell_averages_quality_shrunk_observations() {
    let model = MeanProbability::new(MeanParams {
        blur: 0.0,
        ..Default::default()
    });
    let s = scan(vec![beam(0.0, 2.025, true)], 10.0);
    let mut g = new_grid(&model);
    let hit = g.geometry().world_to_cell(2.025, 0.0);
    let ray = g.geometry().world_to_cell(1.0, 0.0);
    insert(&model, &mut g, &s, &Pose2::IDENTITY, 0.6);
    let v = g.view();
    // 0.5 + (0.95 − 0.5)·0.6 and 0.5 + (0.01 − 0.5)·0.6.
    assert!((v.get(0, hit.0, hit.1) - 0.77).abs() < 1e-6);
    assert!((v.get(0, ray.0, ray.1) - 0.206).abs() < 1e-6);
    assert_eq!((v.get(1, hit.0, hit.1), v.get(1, ray.0, ray.1)), (1.0, 1.0));
    insert(&model, &mut g, &s, &Pose2::IDENTITY, 1.0);
    let v = g.view();
    assert!((v.get(0, hit.0, hit.1) - (0.77 + 0.95) / 2.0).abs() < 1e-6);
    assert_eq!(v.get(1, hit.0, hit.1), 2.0);
    // Unknown cells: weight 0, occupancy 0.5.
    assert_eq!((v.get(0, 500, 500), v.get(1, 500, 500)), (0.5, 0.0));
}

#[test]
fn mean_cell_blurs_walls_and_treats_no_returns_as_free() {
    let model = MeanProbability::new(MeanParams::default());
    let mut g = new_grid(&model);
    // The hit cell is 60 cells out; blur 0.5 m = 10 cells.
    insert(
        &model,
        &mut g,
        &scan(vec![beam(0.0, 3.025, true)], 10.0),
        &Pose2::IDENTITY,
        1.0,
    );
    let at = |cells_before: i32| g.view().occupancy(60 - cells_before, 0) as f64;
    assert!((at(0) - 0.95).abs() < 1e-6);
    for d in 1..10 {
        let expect = 0.95 * (1.0 - (d * d) as f64 / 100.0);
        assert!((at(d) - expect).abs() < 1e-6, "{d} cells before: {}", at(d));
    }
    assert!((at(10) - 0.01).abs() < 1e-6 && (at(30) - 0.01).abs() < 1e-6);
    // No-return: every cell, the last included, observes empty; nothing is blurred.
    let mut g = new_grid(&model);
    insert(
        &model,
        &mut g,
        &scan(vec![beam(0.0, 3.025, false)], 3.025),
        &Pose2::IDENTITY,
        1.0,
    );
    for ix in 0..=60 {
        assert!((g.view().occupancy(ix, 0) - 0.01).abs() < 1e-6, "cell {ix}");
    }
    // Beams past max_range are not inserted.
    let short = MeanProbability::new(MeanParams {
        max_range: 2.0,
        ..Default::default()
    });
    let mut g = new_grid(&short);
    insert(
        &short,
        &mut g,
        &scan(vec![beam(0.0, 3.025, true)], 10.0),
        &Pose2::IDENTITY,
        1.0,
    );
    assert_eq!(g.allocated_tiles(), 0);
}

#[test]
fn footprint_holds_every_written_cell() {
    // Integrating through a view limited to `footprint()` must give exactly what a view with a
    // ring of extra writable tiles gives: no write may fall outside the footprint.
    let blend3 = TinySlamBlend::new(BlendParams {
        hole_width: 1.3,
        ..Default::default()
    });
    let mut all: Vec<Box<dyn CellModel>> = models();
    all.push(Box::new(blend3));
    all.push(Box::new(MeanProbability::new(MeanParams {
        blur: -0.05,
        ..Default::default()
    })));
    for model in &all {
        let mut exact = new_grid(model.as_ref());
        let mut wide = new_grid(model.as_ref());
        for i in 0..40 {
            let (s, pose) = random_scan(1000 + i, 9.0);
            let fp = model.footprint(&s.view(), &pose, RES);
            let mut grown: Vec<TileKey> = fp
                .iter()
                .flat_map(|k| {
                    (-1..=1).flat_map(move |dy| {
                        (-1..=1).map(move |dx| TileKey {
                            tx: k.tx + dx,
                            ty: k.ty + dy,
                        })
                    })
                })
                .collect();
            grown.sort_unstable();
            grown.dedup();
            model
                .integrate(&mut exact.view_mut(&fp), &s.view(), &pose, 0.8)
                .unwrap();
            model
                .integrate(&mut wide.view_mut(&grown), &s.view(), &pose, 0.8)
                .unwrap();
        }
        let ev = exact.view();
        let mut compared = 0;
        every_cell(&wide, |ix, iy, c| {
            let layers = c.len() as u32;
            for l in 0..layers {
                assert_eq!(
                    ev.get(l, ix, iy),
                    c[l as usize],
                    "cell ({ix}, {iy}) layer {l}"
                );
            }
            compared += 1;
        });
        assert!(compared > (TILE_SIDE * TILE_SIDE) as usize * 50);
    }
}

#[test]
fn span_spreads_rays_over_the_beam_step() {
    // Two beams 3° apart: with span 3 the gap between them is filled by rays at +1° (from the
    // first beam) and +2° (from the second).
    let s = scan(
        vec![beam(0.0, 8.0, true), beam(3f64.to_radians(), 8.0, true)],
        20.0,
    );
    let one = TinySlamBlend::new(BlendParams {
        span: 1,
        ..Default::default()
    });
    let three = TinySlamBlend::new(BlendParams::default());
    // Column x = 5.025 m: beam 0 crosses cell row 0, beam 3° row 5; rows 1–3 lie between.
    let probe = |m: &TinySlamBlend| {
        let mut g = new_grid(m);
        insert(m, &mut g, &s, &Pose2::IDENTITY, 1.0);
        (1..=3)
            .map(|iy| g.view().occupancy(100, iy))
            .collect::<Vec<_>>()
    };
    assert_eq!(probe(&one), [0.5; 3], "span 1 leaves the gap unobserved");
    let filled = probe(&three);
    assert!(
        filled[0] < 0.5 && filled[2] < 0.5,
        "span 3 fills it: {filled:?}"
    );
}

#[test]
fn factories_build_cell_models() {
    let ps = plugins();
    let names: Vec<_> = ps.iter().map(|f| f.info().name).collect();
    assert_eq!(names, ["tinyslam_blend", "mean_probability"]);
    for f in ps {
        let info = f.info();
        assert!(info.params.iter().all(|s| !s.doc.is_empty()));
        let Stage::CellModel(m) = f.create(&ParamValues::defaults(&info.params), 0).unwrap() else {
            panic!("not a cell model")
        };
        let l = m.layout();
        assert_eq!(l.names[0], "occupancy");
        assert_eq!(l.defaults[0], 0.5);
        assert_eq!(l.names.len(), l.defaults.len());
    }
}

#[test]
fn span_rays_are_centred_on_their_beam() {
    // One beam of a scan with a 3° step, span 3: rays at −1°, 0 and +1°, symmetric, so the map
    // is not turned against the beam.
    let s = scan(
        vec![
            beam(-3f64.to_radians(), 1.0, true),
            beam(0.0, 8.0, true),
            beam(3f64.to_radians(), 1.0, true),
        ],
        20.0,
    );
    let model = TinySlamBlend::new(BlendParams::default());
    let mut g = new_grid(&model);
    insert(&model, &mut g, &s, &Pose2::IDENTITY, 1.0);
    let at = |deg: f64| {
        let a = deg.to_radians();
        occ(&g, 7.0 * a.cos(), 7.0 * a.sin())
    };
    assert!(at(1.0) < 0.5 && at(-1.0) < 0.5 && at(0.0) < 0.5);
    assert_eq!(at(1.0), at(-1.0));
    assert_eq!(at(2.0), 0.5);
    assert_eq!(at(-2.0), 0.5);
}

/// tinySLAM's blend as it was written before the ray's cells were collected and prefetched:
/// one `cell_mut` (a bounds test and a table read) per cell, the V profile with its division
/// everywhere. The kept reference for `blend_is_the_reference_blend_bit_for_bit`.
fn reference_blend(
    model: &TinySlamBlend,
    grid: &mut GridViewMut<'_>,
    scan: &ScanView<'_>,
    pose: &Pose2,
    quality: f32,
) {
    let alpha = (model.params.quality * quality as f64).clamp(0.0, 1.0);
    let alpha_free = alpha / 4.0;
    let res = grid.resolution();
    model.rays(scan, pose, res, |c1, c2, cp, hit| {
        bresenham(c1, c2, cp, |ix, iy, k, n, h| {
            let target = if hit {
                let peak = n - h;
                if h == 0 {
                    if k == n { 1.0 } else { 0.0 }
                } else {
                    (1.0 - (k - peak).abs() as f64 / h as f64).max(0.0)
                }
            } else {
                0.0
            };
            if let Some(cell) = grid.cell_mut(ix, iy) {
                let a = if hit { alpha } else { alpha_free };
                let p = (1.0 - a) * cell[0] as f64 + a * target;
                cell[0] = p.clamp(0.0, 1.0) as f32;
            }
        });
    });
}

#[test]
fn blend_is_the_reference_blend_bit_for_bit() {
    // Long rays across many tiles, hole widths from below a cell to several tiles, spread
    // rays, no-returns, and views that may write only part of the footprint (every other
    // tile refused): every cell of every layer must equal the reference's bit for bit.
    let variants = [
        BlendParams::default(),
        BlendParams {
            span: 1,
            hole_width: 0.03,
            ..Default::default()
        },
        BlendParams {
            span: 1,
            hole_width: 4.0,
            no_return_range: 7.0,
            ..Default::default()
        },
    ];
    for (v, params) in variants.into_iter().enumerate() {
        let model = TinySlamBlend::new(params);
        for partial in [false, true] {
            let mut fast = new_grid(&model);
            let mut slow = new_grid(&model);
            for i in 0..30 {
                let (s, pose) = random_scan(7000 + i, 25.0);
                let mut fp = model.footprint(&s.view(), &pose, RES);
                if partial {
                    fp.retain(|k| (k.tx + k.ty) % 2 == 0);
                }
                let q = 0.3 + 0.02 * i as f32;
                model
                    .integrate(&mut fast.view_mut(&fp), &s.view(), &pose, q)
                    .unwrap();
                reference_blend(&model, &mut slow.view_mut(&fp), &s.view(), &pose, q);
            }
            let fv = fast.view();
            let mut compared = 0;
            every_cell(&slow, |ix, iy, c| {
                assert_eq!(
                    fv.cell(ix, iy).map(|f| f[0].to_bits()),
                    Some(c[0].to_bits()),
                    "variant {v}, partial {partial}: cell ({ix}, {iy})"
                );
                compared += 1;
            });
            assert_eq!(fv.written_bounds(), slow.view().written_bounds());
            assert!(
                compared > (TILE_SIDE * TILE_SIDE) as usize * 40,
                "{compared}"
            );
        }
    }
}
