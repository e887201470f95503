use super::*;

fn layout() -> CellLayout {
    CellLayout {
        names: vec!["occupancy".into(), "hits".into()],
        defaults: vec![0.5, 0.0],
    }
}

fn store(n: usize, threshold: f64) -> ParticleStore {
    let mut s = ParticleStore::new(
        ParticlesParams {
            particles: n,
            resample_threshold: threshold,
            ogain: 1.0 / n as f64, // gain 1: weights ∝ exp(l − l_max)
            ..Default::default()
        },
        5,
    );
    s.init(&layout(), &Pose2::IDENTITY).unwrap();
    s
}

fn updates(lls: &[f64]) -> Vec<HypothesisUpdate> {
    lls.iter()
        .enumerate()
        .map(|(i, &l)| HypothesisUpdate {
            predicted: Pose2::new(i as f64, 0.0, 0.0),
            pose: Pose2::new(i as f64, 0.0, 0.0),
            quality: 1.0,
            matched: true,
            score: 0.0,
            log_likelihood: l,
        })
        .collect()
}

fn step(i: u64) -> StepInfo {
    StepInfo {
        step: i,
        scan_index: i,
        stamp: i as f64,
    }
}

#[test]
fn selective_resampling_keeps_the_high_weight_particles() {
    let mut s = store(4, 0.5);
    // Balanced weights: N_eff = N, no resampling; log weights accumulate.
    s.update(&step(0), &updates(&[-1.0, -1.0, -1.0, -1.0]))
        .unwrap();
    assert_eq!(s.resamplings(), 0);
    assert!((s.neff() - 4.0).abs() < 1e-12);
    assert_eq!(s.particles()[2].weight, -1.0);
    // Particle 1 dominates: N_eff ≈ 1 < 2, resample to four copies of it.
    s.update(&step(1), &updates(&[-50.0, 0.0, -50.0, -40.0]))
        .unwrap();
    assert_eq!(s.resamplings(), 1);
    assert_eq!(s.last_resampling(), [1, 1, 1, 1]);
    for p in s.particles() {
        assert_eq!(p.pose, Pose2::new(1.0, 0.0, 0.0));
        assert_eq!(p.weight, 0.0, "weights restart after resampling");
        assert_eq!(p.weight_sum, -1.0, "the run's sum is kept");
    }
    // Two good and two bad: N_eff = 2 is not below 2, no resampling; then below.
    let mut s = store(4, 0.5);
    s.update(&step(0), &updates(&[0.0, -30.0, 0.0, -30.0]))
        .unwrap();
    assert_eq!(s.resamplings(), 0);
    s.update(&step(1), &updates(&[0.0, 0.0, -0.5, 0.0]))
        .unwrap();
    assert_eq!(s.resamplings(), 1);
    let idx = s.last_resampling();
    assert!(idx.iter().all(|&i| i == 0 || i == 2), "{idx:?}");
    assert_eq!(idx.iter().filter(|&&i| i == 0).count(), 2);
    // The best particle is the one with the largest run sum: particle 0's copies.
    assert_eq!(s.best(), 0);
}

#[test]
fn trajectories_share_history_and_follow_ancestry() {
    let mut s = store(3, 0.5);
    s.update(&step(0), &updates(&[0.0, 0.0, 0.0])).unwrap();
    s.update(&step(1), &updates(&[0.0, 0.0, 0.0])).unwrap();
    s.update(&step(2), &updates(&[-100.0, -100.0, 0.0]))
        .unwrap();
    assert_eq!(s.last_resampling(), [2, 2, 2]);
    for h in 0..3 {
        let t = s.trajectory(h);
        assert_eq!(t.len(), 3);
        assert!(t.iter().all(|p| p.pose.x == 2.0), "particle 2's line");
        assert_eq!(
            t.iter().map(|p| p.scan_index).collect::<Vec<_>>(),
            [0, 1, 2]
        );
    }
    // The copies' nodes hang from one shared parent.
    let parents: Vec<_> = s
        .particles()
        .iter()
        .map(|p| Arc::as_ptr(p.node.as_ref().unwrap().parent.as_ref().unwrap()))
        .collect();
    assert!(parents.windows(2).all(|w| w[0] == w[1]));
}

#[test]
fn copies_share_map_tiles_until_they_write() {
    let mut s = store(3, 0.5);
    let keys = [TileKey { tx: 0, ty: 0 }, TileKey { tx: 1, ty: 0 }];
    s.update(&step(0), &updates(&[0.0, 0.0, 0.0])).unwrap();
    for mut t in s
        .insertion_targets(&[keys.to_vec(), keys.to_vec(), keys.to_vec()])
        .unwrap()
    {
        t.grid.cell_mut(t.hypothesis as i32, 0).unwrap()[1] = 1.0;
    }
    assert_eq!(s.tile_counts(), (6, 6), "each particle wrote its own tiles");
    s.update(&step(1), &updates(&[-100.0, 0.0, -100.0]))
        .unwrap();
    assert_eq!(s.last_resampling(), [1, 1, 1]);
    let p = s.particles();
    assert!(p[0].grid.shares_tile_with(&p[2].grid, keys[0]));
    assert_eq!(s.tile_counts(), (2, 6), "three maps, one set of tiles");
    // The three copies stand at one pose with one map: the scan goes into the first only, and
    // the others take its map at the end of the step, so the written tile stays shared.
    let fps = vec![vec![keys[0]]; 3];
    let targets = s.insertion_targets(&fps).unwrap();
    let targeted: Vec<u32> = targets.iter().map(|t| t.hypothesis).collect();
    assert_eq!(targeted, [0], "one insertion for the three copies");
    for mut t in targets {
        t.grid.cell_mut(5, 5).unwrap()[1] = 7.0;
    }
    s.end_step(&step(1)).unwrap();
    let p = s.particles();
    assert!(p[0].grid.shares_tile_with(&p[2].grid, keys[0]));
    assert!(p[0].grid.shares_every_tile_with(&p[1].grid));
    assert_eq!(
        s.tile_counts(),
        (2, 6),
        "the parent's written tile is freed"
    );
    assert_eq!(
        s.matching_grid(2).unwrap().get(1, 1, 0),
        1.0,
        "history kept"
    );
    assert_eq!(s.matching_grid(2).unwrap().get(1, 5, 5), 7.0);
    // Once their poses differ, each writes its own copy of the tile.
    s.update(&step(2), &updates(&[0.0, 0.0, 0.0])).unwrap();
    for mut t in s.insertion_targets(&fps).unwrap() {
        t.grid.cell_mut(5, 5).unwrap()[1] = t.hypothesis as f32;
    }
    s.end_step(&step(2)).unwrap();
    let p = s.particles();
    assert!(!p[0].grid.shares_tile_with(&p[1].grid, keys[0]));
    assert!(p[0].grid.shares_tile_with(&p[1].grid, keys[1]));
    assert_eq!(s.tile_counts(), (4, 6));
    assert_eq!(s.matching_grid(2).unwrap().get(1, 5, 5), 2.0);
}

#[test]
fn finish_keeps_the_best_particle_and_reports_the_whole_set() {
    let mut s = store(3, 0.0); // never resamples: the particles keep their own weights
    let keys = [TileKey { tx: 0, ty: 0 }, TileKey { tx: 1, ty: 0 }];
    s.update(&step(0), &updates(&[-3.0, -1.0, -2.0])).unwrap();
    for mut t in s
        .insertion_targets(&[keys.to_vec(), keys.to_vec(), keys.to_vec()])
        .unwrap()
    {
        t.grid.cell_mut(t.hypothesis as i32, 0).unwrap()[1] = 1.0 + t.hypothesis as f32;
    }
    let best = s.best();
    assert_eq!(best, 1, "the highest weight sum");
    let trajectory = s.trajectory(best);
    let pose = s.pose(best);
    let stats_before = s.stats();
    s.finish().unwrap();
    assert_eq!(s.hypotheses(), 1, "only the best particle is kept");
    assert_eq!(s.best(), 0);
    assert_eq!(s.pose(0), pose);
    assert_eq!(s.trajectory(0), trajectory);
    let map = s.output_grid(0);
    assert_eq!(map.get(1, 1, 0), 2.0, "the best particle's own map");
    assert_eq!(map.get(1, 0, 0), 0.0, "not another particle's");
    assert_eq!(s.tile_counts(), (2, 2), "the others' tiles are freed");
    // The statistics still describe the set as it was at the end of input.
    assert_eq!(s.stats(), stats_before);
    let stat = |k: &str| stats_before.iter().find(|(n, _)| n == k).unwrap().1;
    assert_eq!(
        (
            stat("particles"),
            stat("distinct_tiles"),
            stat("particle_tiles")
        ),
        (3.0, 6.0, 6.0)
    );
}

#[test]
fn resampling_is_seeded_and_long_trees_drop() {
    let run = |seed| {
        let mut s = ParticleStore::new(
            ParticlesParams {
                particles: 10,
                ..Default::default()
            },
            seed,
        );
        s.init(&layout(), &Pose2::IDENTITY).unwrap();
        for k in 0..20_000u64 {
            let lls: Vec<f64> = (0..10)
                .map(|i| -(((i * 7 + k) % 10) as f64) * 30.0)
                .collect();
            s.update(&step(k), &updates(&lls)).unwrap();
        }
        (
            s.best(),
            s.trajectory(s.best()).len(),
            s.resamplings(),
            s.last_resampling().to_vec(),
        )
    };
    let a = run(1);
    assert_eq!(a, run(1));
    assert_eq!(a.1, 20_000);
    assert!(a.2 > 0);
}

#[test]
fn wrong_counts_are_errors() {
    let mut s = store(2, 0.5);
    assert!(s.update(&step(0), &updates(&[0.0])).is_err());
    assert!(s.update(&step(0), &updates(&[0.0, f64::NAN])).is_err());
    assert!(s.insertion_targets(&[vec![]]).is_err());
    let mut fresh = ParticleStore::new(ParticlesParams::default(), 0);
    assert!(fresh.update(&step(0), &updates(&[0.0])).is_err());
    assert_eq!(fresh.output_grid(0).layers(), 1);
}

#[test]
fn insertions_beyond_the_memory_budget_are_refused_before_they_allocate() {
    let tile = (2 * slam_core::grid::TILE_CELLS * 4) as u64;
    let row = |y: i32| -> Vec<TileKey> { (0..10).map(|x| TileKey { tx: x, ty: y }).collect() };
    // Four particles, ten tiles each per scan: one scan's maps take 40 tiles.
    let mut s = store(4, 0.0);
    // At four poses: particles at one pose with one map would take a single insertion.
    s.update(&step(0), &updates(&[0.0; 4])).unwrap();
    s.budget = Some(3 * 40 * tile + 1000);
    let fp = |y: i32| vec![row(y); 4];
    s.insertion_targets(&fp(0)).unwrap();
    // The same tiles again and again: the exact count finds nothing new each time.
    for _ in 0..20 {
        s.insertion_targets(&fp(0)).unwrap();
    }
    assert_eq!(s.tile_counts().0, 40);
    // New tiles: two more rows fit, the fourth would pass the budget.
    s.insertion_targets(&fp(1)).unwrap();
    s.insertion_targets(&fp(2)).unwrap();
    let Err(e) = s.insertion_targets(&fp(3)) else {
        panic!("a fourth row of new tiles was accepted");
    };
    let e = e.to_string();
    assert!(e.contains("above the memory budget"), "{e}");
    assert_eq!(s.tile_counts().0, 120, "the refused scan allocated nothing");
    // The first insertion is checked against its estimate: 10000 particles of 10 tiles
    // (800 MB) against 256 MiB.
    let mut big = store(10000, 0.0);
    big.budget = Some(1 << 28);
    let Err(e) = big.insertion_targets(&vec![row(0); 10000]) else {
        panic!("10000 particles accepted");
    };
    let e = e.to_string();
    assert!(e.contains("10000 particles need at least"), "{e}");
    assert_eq!(big.tile_counts().0, 0);
}
