use super::*;
use slam_core::params::ParamValues;

#[test]
fn parameters_are_the_set_keys_and_every_submap_graph_key() {
    let specs = ParticleGraphParams::specs();
    let mut names: Vec<&str> = specs.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names.len(),
        ParticleKeys::specs().len() + SubmapParams::specs().len()
    );
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), specs.len(), "no key twice");
    let p = ParticleGraphParams::from_values(&ParamValues::defaults(&specs)).unwrap();
    assert_eq!(p, ParticleGraphParams::default());
    assert_eq!(p.graph.num_range_data, 90);
}

#[test]
fn the_closure_mixture_prefers_consistent_closures() {
    let k = ParticleKeys::default();
    let small = Pose2::new(0.01, -0.02, 0.005);
    let large = Pose2::new(0.8, 0.3, 0.1);
    let rejected = closure_log_likelihood(&[(false, large)], &k);
    assert_eq!(rejected, -0.5 * k.loop_closure_outlier_chi2);
    // The error of a rejected closure does not matter.
    assert_eq!(rejected, closure_log_likelihood(&[(false, small)], &k));
    let kept_small = closure_log_likelihood(&[(true, small)], &k);
    let kept_large = closure_log_likelihood(&[(true, large)], &k);
    assert!(kept_small > rejected && rejected > kept_large);
    let expected = -0.5 * (0.0005 / 0.01 + 0.005f64.powi(2) / 0.035f64.powi(2));
    assert!((kept_small - expected).abs() < 1e-12);
    // Independent measurements add up.
    let both = closure_log_likelihood(&[(true, small), (false, large)], &k);
    assert!((both - kept_small - rejected).abs() < 1e-12);
}

fn layout() -> CellLayout {
    CellLayout {
        names: vec!["occupancy".into()],
        defaults: vec![0.5],
    }
}

fn update(pose: Pose2, log_likelihood: f64) -> HypothesisUpdate {
    HypothesisUpdate {
        predicted: pose,
        pose,
        quality: 1.0,
        matched: true,
        score: 0.5,
        log_likelihood,
    }
}

#[test]
fn particles_are_weighted_by_likelihood_and_resampled_with_their_graphs() {
    let p = ParticleGraphParams {
        set: ParticleKeys {
            particles: 4,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut s = ParticleGraphStore::new(p, 3);
    assert!(
        s.update(
            &StepInfo {
                step: 0,
                scan_index: 0,
                stamp: 0.0
            },
            &[]
        )
        .is_err()
    );
    s.init(&layout(), &Pose2::IDENTITY).unwrap();
    assert_eq!(s.hypotheses(), 4);
    let fp = vec![vec![TileKey { tx: 0, ty: 0 }]; 4];
    for i in 0..3u64 {
        let info = StepInfo {
            step: i,
            scan_index: i,
            stamp: i as f64,
        };
        // Particle 2 explains every scan far better than the others, and is a little ahead.
        let ups: Vec<_> = (0..4)
            .map(|h| {
                let x = 0.3 * i as f64 + if h == 2 { 0.05 } else { 0.0 };
                update(Pose2::new(x, 0.0, 0.0), if h == 2 { 0.0 } else { -500.0 })
            })
            .collect();
        s.update(&info, &ups).unwrap();
        let targets = s.insertion_targets(&fp).unwrap();
        // Two active submaps at most and the node's one-scan grid, per particle.
        assert!(targets.iter().all(|t| t.hypothesis < 4));
        drop(targets);
        s.end_step(&info).unwrap();
    }
    // N_eff fell to ~1 at the first step: every particle is now a copy of particle 2,
    // graph included.
    assert!(s.resamplings() >= 1);
    for h in 0..4 {
        assert!((s.pose(h).x - 0.65).abs() < 1e-12, "{:?}", s.pose(h));
        assert_eq!(s.trajectory(h).len(), 3);
    }
    let w = s.weights();
    assert!(w.iter().all(|x| (x - 0.25).abs() < 1e-12), "{w:?}");
    assert!(
        s.update(
            &StepInfo {
                step: 3,
                scan_index: 3,
                stamp: 3.0
            },
            &[update(Pose2::new(f64::NAN, 0.0, 0.0), 0.0); 4]
        )
        .is_err()
    );
    assert!(s.apply_optimization(&OptimizeReport::default()).is_err());
}

/// Drives `s` through `steps` steps, each inserting `tiles` tiles of new ground, with equal
/// likelihoods; stops at the first refused insertion and returns its error.
fn drive(s: &mut ParticleGraphStore, steps: u64, tiles: i32) -> Result<()> {
    for i in 0..steps {
        let first = i as i32 * tiles;
        let fp: Vec<Vec<TileKey>> = vec![
            (first..first + tiles)
                .map(|tx| TileKey { tx, ty: 0 })
                .collect();
            s.hypotheses()
        ];
        let info = StepInfo {
            step: i,
            scan_index: i,
            stamp: i as f64,
        };
        let ups = vec![update(Pose2::new(0.3 * i as f64, 0.0, 0.0), 0.0); s.hypotheses()];
        s.update(&info, &ups)?;
        let mut targets = s.insertion_targets(&fp)?;
        for t in &mut targets {
            for tx in first..first + tiles {
                let ix = tx * slam_core::grid::TILE_SIDE;
                if let Some(c) = t.grid.cell_mut(ix, 0) {
                    c[0] = 0.9;
                }
            }
        }
        drop(targets);
        s.end_step(&info)?;
    }
    Ok(())
}

#[test]
fn the_particles_maps_are_counted_once_and_refused_beyond_the_memory_budget() {
    let p = ParticleGraphParams {
        set: ParticleKeys {
            particles: 4,
            ..Default::default()
        },
        ..Default::default()
    };
    let tile = (slam_core::grid::TILE_CELLS * 4) as u64;
    // Within the budget: the particles' submaps hold the 3 × 8 tiles each wrote.
    let mut s = ParticleGraphStore::new(p.clone(), 3);
    s.init(&layout(), &Pose2::IDENTITY).unwrap();
    drive(&mut s, 3, 8).unwrap();
    let bytes = s.memory_bytes();
    assert!(bytes >= 24 * tile && bytes <= 4 * 2 * 24 * tile, "{bytes}");
    // A budget the first scans fit in but the run does not: refused with one sentence, at an
    // insertion, before it allocates.
    let mut s = ParticleGraphStore::new(p, 3);
    s.init(&layout(), &Pose2::IDENTITY).unwrap();
    s.set_budget(4 * 3 * 8 * tile * 2);
    let e = drive(&mut s, 50, 8).unwrap_err().to_string();
    assert!(
        e.contains("the submap graphs of 4 particles hold")
            && e.contains("above the memory budget")
            && e.contains("use fewer particles"),
        "{e}"
    );
    assert!(
        s.memory_bytes() <= 4 * 3 * 8 * tile * 2,
        "{}",
        s.memory_bytes()
    );
}
