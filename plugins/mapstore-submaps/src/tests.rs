use super::*;
use crate::background::{Batch, PairMatch, PairTask, match_pair, release};
use crate::branch_and_bound::{match_bnb, match_exhaustive, search_bnb};
use slam_core::grid::TiledGrid;
use slam_core::params::ParamValues;
use slam_core::rng::{stream, uniform01};

/// A grid of 128 × 128 cells around the origin, each set to `value()`, row by row.
fn grid_of(mut value: impl FnMut() -> f32) -> TiledGrid {
    let mut g = TiledGrid::new(0.05, vec![0.5]);
    let keys: Vec<TileKey> = (-2..2)
        .flat_map(|tx| (-2..2).map(move |ty| TileKey { tx, ty }))
        .collect();
    let mut v = g.view_mut(&keys);
    for iy in -64..64 {
        for ix in -64..64 {
            v.cell_mut(ix, iy).unwrap()[0] = value();
        }
    }
    g
}

/// A random grid: blobs of occupied cells on observed free space, some cells left unknown.
fn random_grid(seed: u64) -> TiledGrid {
    let mut rng = stream(seed, &[1]);
    grid_of(|| {
        let r = uniform01(&mut rng) as f32;
        if r < 0.1 {
            0.5 // unknown
        } else if r < 0.3 {
            0.6 + 0.3 * uniform01(&mut rng) as f32
        } else {
            0.1 + 0.3 * uniform01(&mut rng) as f32
        }
    })
}

#[test]
fn branch_and_bound_finds_the_exhaustive_optimum() {
    for seed in 0..6u64 {
        let g = random_grid(seed);
        let mut rng = stream(seed, &[2]);
        let points: Vec<Point> = (0..40)
            .map(|_| {
                (
                    3.0 * uniform01(&mut rng) - 1.5,
                    3.0 * uniform01(&mut rng) - 1.5,
                )
            })
            .collect();
        let depth = 1 + (seed as u32 % 4) * 2;
        let stack = PrecomputationStack::new(&g.view(), 0.1, depth);
        let o = BnbOptions {
            linear_search_window: 0.6,
            angular_search_window: 0.1,
            min_score: 0.2,
        };
        let initial = Pose2::new(0.1, -0.2, 0.3);
        let (found, evaluations) = search_bnb(&stack, &points, &initial, &o);
        let bnb = found.expect("a match above 0.2");
        let (best, score) = match_exhaustive(&stack, &points, &initial, &o).expect("exists");
        assert!(
            (bnb.score - score).abs() < 1e-12,
            "seed {seed} depth {depth}: {} vs {score}",
            bnb.score
        );
        assert_eq!(best[0], bnb.pose, "seed {seed}: {} poses tie", best.len());
        assert!(evaluations > 0);
    }
}

/// Where many poses score alike, both searches return the first in (rotation, x, y) order,
/// as the exhaustive search does: here every pose of the window scores the same, on a grid
/// of one probability.
#[test]
fn ties_go_to_the_first_rotation_and_offset() {
    let g = grid_of(|| 0.7);
    let points: Vec<Point> = (0..30).map(|i| (0.02 * i as f64 - 0.3, 0.1)).collect();
    let o = BnbOptions {
        linear_search_window: 0.3,
        angular_search_window: 0.1,
        min_score: 0.5,
    };
    let initial = Pose2::new(0.05, -0.1, 0.2);
    for depth in [1, 3, 5] {
        let stack = PrecomputationStack::new(&g.view(), 0.1, depth);
        let (best, _) = match_exhaustive(&stack, &points, &initial, &o).expect("0.7 > 0.5");
        assert!(best.len() > 100, "{} poses tie", best.len());
        let grouped = match_bnb(&stack, &points, &initial, &o).expect("a match");
        let (plain, _) =
            branch_and_bound::search_one_by_one_for_test(&stack, &points, &initial, &o);
        assert_eq!(grouped.pose, best[0], "depth {depth}");
        assert_eq!(plain.expect("a match").pose, best[0], "depth {depth}");
    }
}

/// Bounding groups of rotations changes how much is scored, never the answer: the same
/// pose and score as the search over offsets alone (Cartographer's) and the exhaustive
/// search, or the same rejection,
/// on random grids, clouds up to 3 m, windows up to ±0.5 rad (up to about 60 rotations), every
/// depth, and bars from easy to unreachable.
#[test]
fn grouped_rotations_give_the_answer_of_the_plain_search() {
    let (mut matched, mut rejected, mut grouped_ran) = (0, 0, 0);
    for seed in 0..24u64 {
        let g = random_grid(seed);
        let mut rng = stream(seed, &[3]);
        let mut draw = |lo: f64, hi: f64| lo + (hi - lo) * uniform01(&mut rng);
        let reach = draw(0.5, 3.0);
        let points: Vec<Point> = (0..(10 + seed as usize * 7))
            .map(|_| (draw(-reach, reach), draw(-reach, reach)))
            .collect();
        let depth = 1 + seed as u32 % 7;
        let stack = PrecomputationStack::new(&g.view(), 0.1, depth);
        let o = BnbOptions {
            linear_search_window: draw(0.1, 1.2),
            angular_search_window: draw(0.0, 0.5),
            min_score: draw(0.3, 0.75),
        };
        let initial = Pose2::new(draw(-0.5, 0.5), draw(-0.5, 0.5), draw(-3.0, 3.0));
        assert!(
            branch_and_bound::steps_within_a_cell_for_test(&stack, &points, &initial, &o),
            "seed {seed}: a rotation step moved a cell by more than one"
        );
        let (grouped, n_grouped) = search_bnb(&stack, &points, &initial, &o);
        let (plain, n_plain) =
            branch_and_bound::search_one_by_one_for_test(&stack, &points, &initial, &o);
        assert_eq!(grouped, plain, "seed {seed} depth {depth} {o:?}");
        let exhaustive = match_exhaustive(&stack, &points, &initial, &o);
        assert_eq!(
            grouped.map(|m| m.pose),
            exhaustive.map(|(best, _)| best[0]),
            "seed {seed} depth {depth} {o:?}"
        );
        match grouped {
            Some(_) => matched += 1,
            None => rejected += 1,
        }
        // Depths 1 and 2 have no groups (a level's spread is 2^level / 4).
        if depth >= 3 && n_grouped != n_plain {
            grouped_ran += 1;
        }
    }
    // Both outcomes are exercised, and so are the groups.
    assert!(
        matched >= 4 && rejected >= 4,
        "{matched} matched, {rejected} rejected"
    );
    assert!(
        grouped_ran >= 12,
        "the groups changed the work in {grouped_ran} searches"
    );
}

#[test]
fn branch_and_bound_rejects_below_min_score() {
    let g = random_grid(9);
    let stack = PrecomputationStack::new(&g.view(), 0.1, 4);
    let points = vec![(0.3, 0.1), (-0.5, 0.7)];
    let o = BnbOptions {
        linear_search_window: 0.3,
        angular_search_window: 0.05,
        min_score: 0.9,
    };
    assert!(match_bnb(&stack, &points, &Pose2::IDENTITY, &o).is_none());
    assert!(match_exhaustive(&stack, &points, &Pose2::IDENTITY, &o).is_none());
}

#[test]
fn precomputation_levels_bound_their_windows() {
    let g = random_grid(4);
    let stack = PrecomputationStack::new(&g.view(), 0.1, 4);
    let pts = [(0.0, 0.0)];
    let o = BnbOptions {
        linear_search_window: 0.0,
        angular_search_window: 0.0,
        min_score: 0.1,
    };
    // The single point at every offset: level-0 scores equal the cell's probability.
    let m = match_bnb(&stack, &pts, &Pose2::new(0.52, 0.33, 0.0), &o).unwrap();
    let p = g.view().occupancy(10, 6) as f64;
    assert!(
        (m.score - p.clamp(0.1, 0.9)).abs() < 0.8 / 255.0,
        "{} vs {p}",
        m.score
    );
}

#[test]
fn sampler_lets_through_its_ratio() {
    let mut s = FixedRatioSampler::default();
    let n = (0..1000).filter(|_| s.pulse(0.3)).count();
    assert_eq!(n, 300);
}

fn layout() -> CellLayout {
    CellLayout {
        names: vec!["occupancy".into()],
        defaults: vec![0.5],
    }
}

fn step(i: u64, stamp: f64) -> StepInfo {
    StepInfo {
        step: i,
        scan_index: i,
        stamp,
    }
}

fn upd(pose: Pose2) -> HypothesisUpdate {
    HypothesisUpdate {
        predicted: pose,
        pose,
        quality: 1.0,
        matched: true,
        score: 0.5,
        log_likelihood: 0.0,
    }
}

#[test]
fn motion_filter_and_active_submaps_follow_cartographer() {
    let mut s = SubmapGraphStore::new(SubmapParams {
        num_range_data: 3,
        optimize_every_n_nodes: 4,
        ..Default::default()
    });
    s.init(&layout(), &Pose2::IDENTITY).unwrap();
    let fp = vec![vec![TileKey { tx: 0, ty: 0 }]];
    let mut graphs = 0;
    for i in 0..40u64 {
        // 0.1 m per step: every second scan moves 0.2 m past the last node... (> 0.2 only
        // every third), so some scans are filtered.
        let pose = Pose2::new(0.07 * i as f64, 0.0, 0.0);
        s.update(&step(i, 0.1 * i as f64), &[upd(pose)]).unwrap();
        let n_targets = s.insertion_targets(&fp).unwrap().len();
        s.end_step(&step(i, 0.1 * i as f64)).unwrap();
        if s.new_node {
            assert!(n_targets == 2 || n_targets == 3, "{n_targets}");
        } else {
            assert_eq!(n_targets, 0);
        }
        assert!(s.active.len() <= 2);
        if let Some(g) = s.pose_graph() {
            graphs += 1;
            assert_eq!(g.poses.len(), s.submaps.len() + s.nodes.len());
            assert!(g.fixed[0]);
            let report = OptimizeReport {
                poses: g.poses.clone(),
                ..Default::default()
            };
            s.apply_optimization(&report).unwrap();
        }
    }
    let (nodes, submaps) = s.counts();
    // Nodes every 3 scans (0.21 m > 0.2 m), the first scan too.
    assert_eq!(nodes, 14);
    // A new submap every 3 nodes.
    assert_eq!(submaps, 5);
    assert!(s.submaps[0].finished && s.submaps[0].nodes.len() == 6);
    assert_eq!(graphs, 3);
    assert_eq!(s.trajectory(0).len(), 40);
    let tr = s.trajectory(0);
    assert!((tr[39].pose.x - 0.07 * 39.0).abs() < 1e-12);
    s.finish().unwrap();
    assert!(s.pose_graph().is_some(), "final graph after finish");
}

#[test]
fn time_alone_makes_a_node() {
    let mut s = SubmapGraphStore::new(SubmapParams::default());
    s.init(&layout(), &Pose2::IDENTITY).unwrap();
    s.update(&step(0, 0.0), &[upd(Pose2::IDENTITY)]).unwrap();
    s.update(&step(1, 4.0), &[upd(Pose2::IDENTITY)]).unwrap();
    assert!(!s.new_node);
    s.update(&step(2, 5.5), &[upd(Pose2::IDENTITY)]).unwrap();
    assert!(s.new_node);
    s.update(&step(3, 5.6), &[upd(Pose2::new(0.0, 0.0, 0.02))])
        .unwrap();
    assert!(s.new_node, "1° turned");
}

#[test]
fn bad_input_is_an_error() {
    let mut s = SubmapGraphStore::new(SubmapParams::default());
    assert!(s.update(&step(0, 0.0), &[upd(Pose2::IDENTITY)]).is_err());
    s.init(&layout(), &Pose2::IDENTITY).unwrap();
    assert!(s.update(&step(0, 0.0), &[]).is_err());
    assert!(
        s.update(&step(0, 0.0), &[upd(Pose2::new(f64::NAN, 0.0, 0.0))])
            .is_err()
    );
    assert!(s.apply_optimization(&OptimizeReport::default()).is_err());
    let f = &plugins()[0];
    let info = f.info();
    assert!(matches!(
        f.create(&ParamValues::defaults(&info.params), 0).unwrap(),
        Stage::MapStore(_)
    ));
}

/// Pair tasks on random grids (two submaps, twelve node clouds).
fn pair_tasks() -> (Vec<PairTask>, BnbOptions, LsOptions) {
    let grids: Vec<Arc<TiledGrid>> = (0..2).map(|s| Arc::new(random_grid(20 + s))).collect();
    let stacks: Vec<Arc<PrecomputationStack>> = grids
        .iter()
        .map(|g| Arc::new(PrecomputationStack::new(&g.view(), 0.1, 3)))
        .collect();
    let tasks = (0..12)
        .map(|k| {
            let mut rng = stream(k as u64, &[3]);
            let points: Vec<Point> = (0..30)
                .map(|_| {
                    (
                        3.0 * uniform01(&mut rng) - 1.5,
                        3.0 * uniform01(&mut rng) - 1.5,
                    )
                })
                .collect();
            PairTask {
                node: k,
                submap: k % 2,
                stack: Arc::clone(&stacks[k % 2]),
                grid: Arc::clone(&grids[k % 2]),
                points: Arc::new(points),
                submap_local: Pose2::new(0.2, -0.1, 0.0),
                initial: Pose2::new(0.05 * k as f64, -0.1, 0.02 * k as f64),
            }
        })
        .collect();
    let bnb = BnbOptions {
        linear_search_window: 0.3,
        angular_search_window: 0.1,
        min_score: 0.3,
    };
    let ls = LsOptions {
        weights: LsWeights {
            occupied_space: 20.0,
            translation: 10.0,
            rotation: 1.0,
        },
        max_iterations: 10,
        unknown_probability: 0.1,
    };
    (tasks, bnb, ls)
}

fn same_matches(a: &[PairMatch], b: &[PairMatch]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            (x.node, x.submap, x.evaluations) == (y.node, y.submap, y.evaluations)
                && x.relative == y.relative
        })
}

#[test]
fn background_matches_equal_matching_in_place_in_pair_order() {
    let (tasks, bnb, ls) = pair_tasks();
    let in_place: Vec<PairMatch> = tasks.iter().map(|t| match_pair(t, &bnb, &ls)).collect();
    assert!(
        in_place.iter().filter(|m| m.relative.is_some()).count() >= 3,
        "too few matches to compare: {}",
        in_place.len()
    );
    // Rejected pairs count their scored candidates too.
    assert!(in_place.iter().all(|m| m.evaluations > 0));
    // Joined at once (the joining thread matches most pairs itself) and after the pool had
    // time to match them all: the same matches in the same order.
    let spawn = |tasks| {
        let batch = Batch::new(tasks, bnb, ls);
        release(std::slice::from_ref(&batch));
        batch
    };
    let (tasks_b, ..) = pair_tasks();
    let now = spawn(tasks_b).wait();
    let (tasks_c, ..) = pair_tasks();
    let later = spawn(tasks_c);
    std::thread::sleep(std::time::Duration::from_millis(200));
    let later = later.wait();
    assert!(same_matches(&in_place, &now));
    assert!(same_matches(&in_place, &later));
    // Never released: the join matches every pair itself.
    let (tasks_e, ..) = pair_tasks();
    assert!(same_matches(
        &in_place,
        &Batch::new(tasks_e, bnb, ls).wait()
    ));
    // Several batches released together, their pairs (alternating between two submaps) taken
    // by submap: each batch still joins in its own pair order, now or after the pool ran.
    for pause in [0, 200] {
        let (mut tasks_f, ..) = pair_tasks();
        let mut batches = Vec::new();
        while !tasks_f.is_empty() {
            let rest = tasks_f.split_off(tasks_f.len().min(5));
            batches.push(Batch::new(std::mem::replace(&mut tasks_f, rest), bnb, ls));
        }
        release(&batches);
        std::thread::sleep(std::time::Duration::from_millis(pause));
        let joined: Vec<PairMatch> = batches.iter().flat_map(|b| b.wait()).collect();
        assert!(same_matches(&in_place, &joined), "pause {pause} ms");
    }
    // Joining from the only thread of a rayon pool does not wait on queued work.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (tasks_d, ..) = pair_tasks();
    let inside = pool.install(|| spawn(tasks_d).wait());
    assert!(same_matches(&in_place, &inside));
}

#[test]
fn a_panic_in_a_background_match_is_raised_at_the_join() {
    fn explode(t: &PairTask, bnb: &BnbOptions, ls: &LsOptions) -> PairMatch {
        if t.node == 7 {
            panic!("pair 7 exploded");
        }
        match_pair(t, bnb, ls)
    }
    let (tasks, bnb, ls) = pair_tasks();
    let batch = Batch::with_match(tasks, bnb, ls, explode);
    release(std::slice::from_ref(&batch));
    let err = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| batch.wait()))
        .expect_err("the join must fail");
    assert_eq!(slam_core::error::panic_message(&*err), "pair 7 exploded");
}

/// The four children scored in one pass (packed cells on levels 2 and up, cell by cell below)
/// give the sums of scoring each child alone, also for points beyond the grid; with a bar,
/// a child's sum is exact when it beats the bar and at most the bar otherwise.
#[test]
fn children_scored_together_equal_children_scored_alone() {
    let stack = PrecomputationStack::new(&random_grid(7).view(), 0.1, 6);
    let mut rng = stream(9, &[2]);
    let mut draw = |lo: i32, hi: i32| lo + ((hi - lo) as f64 * uniform01(&mut rng)) as i32;
    for level in 0..5 {
        let half = 1 << level;
        for _ in 0..40 {
            // 37 points, some beyond the 128 × 128 cells of the grid.
            let cells: Vec<(i32, i32)> = (0..37).map(|_| (draw(-90, 90), draw(-90, 90))).collect();
            let at = (draw(-20, 20), draw(-20, 20));
            let alone: Vec<u64> = [(0, 0), (0, half), (half, 0), (half, half)]
                .iter()
                .map(|&(ox, oy)| {
                    stack.candidate_sum_for_test(level, &cells, (at.0 + ox, at.1 + oy), 0)
                })
                .collect();
            let all = [true; 4];
            let (together, chunks) = stack.children_sums_for_test(level, &cells, at, all, 0);
            assert_eq!(together.map(u64::from).to_vec(), alone, "level {level}");
            // Each child's chunk sums add up to its sum: what its own children are bounded by.
            for (c, chunk) in chunks.chunks(chunks.len() / 4).enumerate() {
                assert_eq!(chunk.iter().map(|&v| v as u64).sum::<u64>(), alone[c]);
            }
            // A child never scores above its parent on the level above.
            let parent = stack.candidate_sum_for_test(level + 1, &cells, at, 0);
            assert!(alone.iter().all(|&c| c <= parent), "level {level}");
            let bar = alone.iter().sum::<u64>() / 4;
            let (pruned, _) = stack.children_sums_for_test(level, &cells, at, all, bar);
            for (c, &exact) in alone.iter().enumerate() {
                if exact > bar {
                    assert_eq!(pruned[c] as u64, exact);
                } else {
                    assert!(pruned[c] as u64 <= bar);
                }
            }
        }
    }
}
