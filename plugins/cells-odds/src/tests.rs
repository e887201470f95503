use super::*;
use slam_core::grid::TiledGrid;
use slam_core::params::ParamValues;
use slam_core::{Beam, Scan};

fn model() -> ProbabilityOdds {
    ProbabilityOdds::new(OddsParams::default()).unwrap()
}

fn scan(beams: &[(f64, f32, bool)]) -> Scan {
    Scan {
        stamp: 0.0,
        index: 0,
        origin_x: 0.0,
        origin_y: 0.0,
        range_max: 50.0,
        beams: beams
            .iter()
            .map(|&(a, r, hit)| Beam {
                dir_x: a.cos() as f32,
                dir_y: a.sin() as f32,
                range: r,
                hit,
            })
            .collect(),
    }
}

fn insert(m: &ProbabilityOdds, g: &mut TiledGrid, s: &Scan, pose: &Pose2) {
    let fp = m.footprint(&s.view(), pose, g.geometry().resolution);
    m.integrate(&mut g.view_mut(&fp), &s.view(), pose, 1.0)
        .unwrap();
}

#[test]
fn updates_match_hand_computed_odds() {
    let m = model();
    let close = |a: f32, b: f64| (a as f64 - b).abs() < 3e-5;
    assert!(close(m.apply(UNKNOWN, true), 0.55));
    assert!(close(m.apply(UNKNOWN, false), 0.49));
    // odds(0.55)² = 1.4938 → p = 0.59901
    let two = m.apply(m.apply(UNKNOWN, true), true);
    assert!(close(two, 0.599_01), "{two}");
    // 0.55 then a miss: odds 1.2222 · 0.96078 = 1.17429 → 0.54009
    let hm = m.apply(m.apply(UNKNOWN, true), false);
    assert!(close(hm, 0.540_09), "{hm}");
}

#[test]
fn probabilities_are_clamped() {
    let m = model();
    let (mut hi, mut lo) = (UNKNOWN, UNKNOWN);
    for _ in 0..200 {
        hi = m.apply(hi, true);
        lo = m.apply(lo, false);
    }
    assert_eq!(hi, 0.9);
    assert!((lo - 0.1).abs() < 1e-7, "{lo}");
    assert_eq!(m.apply(hi, true), hi);
}

#[test]
fn each_cell_changes_once_per_scan_and_hits_win() {
    let m = model();
    let mut g = TiledGrid::new(0.05, vec![UNKNOWN]);
    // Two beams ending in the same cell, and a third ray passing through that cell further
    // on: the cell gets one hit and no miss.
    let s = scan(&[(0.0, 1.01, true), (0.0, 1.02, true), (0.0, 2.0, true)]);
    insert(&m, &mut g, &s, &Pose2::IDENTITY);
    let v = g.view();
    let hit_cell = v.world_to_cell(1.01, 0.0);
    assert!((v.occupancy(hit_cell.0, hit_cell.1) - 0.55).abs() < 3e-5);
    // The cells before it: one miss although three rays cross them.
    assert!((v.occupancy(5, 0) - 0.49).abs() < 3e-5);
    // Far end: hit.
    let far = v.world_to_cell(2.0, 0.0);
    assert!((v.occupancy(far.0, far.1) - 0.55).abs() < 3e-5);
    // Outside the rays: unknown.
    assert_eq!(v.occupancy(5, 10), UNKNOWN);
}

#[test]
fn far_returns_and_no_returns_become_short_free_rays() {
    let m = model();
    let mut g = TiledGrid::new(0.05, vec![UNKNOWN]);
    let s = scan(&[
        (0.0, 40.0, true),
        (std::f64::consts::FRAC_PI_2, 50.0, false),
    ]);
    insert(&m, &mut g, &s, &Pose2::IDENTITY);
    let v = g.view();
    assert!((v.occupancy(80, 0) - 0.49).abs() < 3e-5, "4 m: free");
    assert!(
        (v.occupancy(99, 0) - 0.49).abs() < 3e-5,
        "5 m end cell: free"
    );
    assert_eq!(v.occupancy(120, 0), UNKNOWN, "beyond 5 m: untouched");
    assert_eq!(
        v.occupancy(799, 0),
        UNKNOWN,
        "no hit at 40 m (beyond max_range)"
    );
    assert!((v.occupancy(0, 90) - 0.49).abs() < 3e-5);
    assert_eq!(v.occupancy(0, 120), UNKNOWN);
}

#[test]
fn footprint_holds_every_changed_cell() {
    let m = model();
    let beams: Vec<(f64, f32, bool)> = (0..360)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 360.0;
            (a, 3.0 + 20.0 * ((i * 37 % 100) as f32 / 100.0), i % 7 != 0)
        })
        .collect();
    let s = scan(&beams);
    let pose = Pose2::new(0.37, -1.2, 0.4);
    let fp = m.footprint(&s.view(), &pose, 0.05);
    let mut n = 0;
    m.trace(&s.view(), &pose, 0.05, |ix, iy, _| {
        n += 1;
        let k = TileKey {
            tx: ix >> slam_core::grid::TILE_SHIFT,
            ty: iy >> slam_core::grid::TILE_SHIFT,
        };
        assert!(fp.binary_search(&k).is_ok());
    });
    assert!(n > 1000);
}

#[test]
fn bad_parameters_are_errors() {
    let p = OddsParams {
        min_probability: 0.5,
        max_probability: 0.5,
        ..Default::default()
    };
    assert!(ProbabilityOdds::new(p).is_err());
    let f = &plugins()[0];
    let info = f.info();
    assert_eq!(info.name, "probability_odds");
    assert!(matches!(
        f.create(&ParamValues::defaults(&info.params), 0).unwrap(),
        Stage::CellModel(_)
    ));
}

/// The level computed with `slam_core::rounding::round_to_i64` is the one std's `round` gives.
#[test]
fn level_of_rounds_as_std_round() {
    // Every level's value reads back as its level, whatever the clamps.
    for (lo, hi) in [(0.1, 0.9), (0.2, 0.8), (0.001, 0.999)] {
        let m = ProbabilityOdds::new(OddsParams {
            min_probability: lo,
            max_probability: hi,
            ..OddsParams::default()
        })
        .unwrap();
        for q in 1..=LEVELS {
            let p = m.level_value[q];
            let plain = (((p as f64 - lo) * ((LEVELS - 1) as f64 / (hi - lo))).round() as i64 + 1)
                .clamp(1, LEVELS as i64) as u16;
            assert_eq!(
                m.level_of(p),
                if p == UNKNOWN { 0 } else { plain },
                "level {q}"
            );
        }
    }
}
