use super::*;
use crate::branch_and_bound;
use crate::test_grids::{grid_of, random_grid};
use slam_core::grid::TiledGrid;
use slam_core::rng::{stream, uniform01};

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

/// A stack built for one search (its window's cells, no level wider than the window) gives
/// the pose and score of the whole grid's stack, or the same rejection, and scores the
/// initial pose as the search scores its own candidate.
#[test]
fn a_stack_for_one_search_gives_the_answer_of_the_whole_grids() {
    let (mut matched, mut smaller) = (0, 0);
    for seed in 0..24u64 {
        let g = random_grid(seed + 100);
        let mut rng = stream(seed, &[4]);
        let mut draw = |lo: f64, hi: f64| lo + (hi - lo) * uniform01(&mut rng);
        let reach = draw(0.3, 1.5);
        let points: Vec<Point> = (0..(10 + seed as usize * 5))
            .map(|_| (draw(-reach, reach), draw(-reach, reach)))
            .collect();
        let depth = 1 + seed as u32 % 8;
        let o = BnbOptions {
            linear_search_window: draw(0.0, 0.8),
            angular_search_window: draw(0.0, 0.5),
            min_score: draw(0.2, 0.7),
        };
        let initial = Pose2::new(draw(-1.0, 1.0), draw(-1.0, 1.0), draw(-3.0, 3.0));
        let whole = PrecomputationStack::new(&g.view(), 0.1, depth);
        let own = PrecomputationStack::for_search(&g.view(), 0.1, depth, &points, &initial, &o);
        let (a, _) = search_bnb(&whole, &points, &initial, &o);
        let (b, _) = search_bnb(&own, &points, &initial, &o);
        assert_eq!(a, b, "seed {seed} depth {depth} {o:?}");
        assert_eq!(
            whole.score(&points, &initial),
            own.score(&points, &initial),
            "seed {seed}"
        );
        // The initial pose is a candidate of its own search: its score is the exhaustive
        // search's for offset 0 and rotation 0, never above the answer.
        let s = discretize(&whole, &points, &initial, &o);
        let mut chunks = vec![0u32; points.len().div_ceil(CHUNK)];
        let at_initial = whole.sum(0, &s.scans[s.n_ang as usize], (0, 0), 0, &mut chunks);
        assert_eq!(
            whole.score(&points, &initial),
            to_score(at_initial, points.len())
        );
        if let Some(m) = a {
            assert!(m.score >= own.score(&points, &initial), "seed {seed}");
            matched += 1;
        }
        if own.bytes() < whole.bytes() {
            smaller += 1;
        }
    }
    assert!(
        matched >= 6 && smaller >= 12,
        "{matched} matched, {smaller} smaller"
    );
}

/// On an empty grid, or for an empty cloud, there is nothing to search.
#[test]
fn a_stack_for_one_search_of_nothing_is_empty() {
    let empty = TiledGrid::new(0.05, vec![0.5]);
    let o = BnbOptions {
        linear_search_window: 1.0,
        angular_search_window: 0.3,
        min_score: 0.2,
    };
    let points = [(1.0, 0.0), (0.0, 1.0)];
    let stack =
        PrecomputationStack::for_search(&empty.view(), 0.1, 7, &points, &Pose2::IDENTITY, &o);
    assert_eq!(stack.depth(), 0);
    assert_eq!(search_bnb(&stack, &points, &Pose2::IDENTITY, &o), (None, 0));
    assert!((stack.score(&points, &Pose2::IDENTITY) - 0.1).abs() < 1e-6);
    let g = random_grid(1);
    let none = PrecomputationStack::for_search(&g.view(), 0.1, 7, &[], &Pose2::IDENTITY, &o);
    assert_eq!(none.depth(), 0);
}

/// The nearest search scores what the plain one scores and, among the poses of that score,
/// returns one no farther from the initial pose; where every pose ties, the initial pose.
#[test]
fn the_nearest_search_keeps_the_best_score_and_prefers_the_initial_pose() {
    let flat = grid_of(|| 0.7);
    let points: Vec<Point> = (0..30).map(|i| (0.02 * i as f64 - 0.3, 0.1)).collect();
    let o = BnbOptions {
        linear_search_window: 0.3,
        angular_search_window: 0.1,
        min_score: 0.5,
    };
    let initial = Pose2::new(0.05, -0.1, 0.2);
    let stack = PrecomputationStack::new(&flat.view(), 0.1, 5);
    let (corner, _) = search_bnb(&stack, &points, &initial, &o);
    let (near, _) = search_bnb_nearest(&stack, &points, &initial, &o, 0.0);
    assert_ne!(
        corner.unwrap().pose,
        initial,
        "the plain search goes to the corner"
    );
    assert_eq!(near.unwrap().pose, initial);
    assert_eq!(near.unwrap().score, corner.unwrap().score);
    let window = |p: &Pose2| {
        ((p.x - initial.x).abs().max((p.y - initial.y).abs()) / o.linear_search_window)
            .max(normalize_angle(p.theta - initial.theta).abs() / o.angular_search_window)
    };
    for seed in 0..12u64 {
        let g = random_grid(seed + 200);
        let mut rng = stream(seed, &[5]);
        let mut draw = |lo: f64, hi: f64| lo + (hi - lo) * uniform01(&mut rng);
        let points: Vec<Point> = (0..40)
            .map(|_| (draw(-1.5, 1.5), draw(-1.5, 1.5)))
            .collect();
        let o = BnbOptions {
            linear_search_window: draw(0.2, 0.8),
            angular_search_window: draw(0.05, 0.4),
            min_score: 0.3,
        };
        let initial = Pose2::new(draw(-0.5, 0.5), draw(-0.5, 0.5), draw(-3.0, 3.0));
        let stack = PrecomputationStack::new(&g.view(), 0.1, 1 + seed as u32 % 7);
        let (a, _) = search_bnb(&stack, &points, &initial, &o);
        let (b, _) = search_bnb_nearest(&stack, &points, &initial, &o, 0.0);
        let (a, b) = (a.expect("a match above 0.3"), b.expect("the same"));
        assert_eq!(a.score, b.score, "seed {seed}");
        assert!(window(&b.pose) <= window(&a.pose) + 1e-9, "seed {seed}");
    }
}
