use super::*;
use crate::background::{Batch, PairMatch, PairTask, match_pair, release};
use slam_core::grid::TiledGrid;
use slam_core::loop_closure::LoopClosureParams;
use slam_core::rng::{stream, uniform01};
use slam_core::stages::{MatchContext, MatchResult, PreparedMap, ScanMatcher};
use slam_scanmatch::branch_and_bound::{BnbOptions, PrecomputationStack, search_bnb};
use slam_scanmatch::filter::cloud_points;
use slam_scanmatch::solver::{LsOptions, LsWeights, match_least_squares};
use slam_scanmatch::test_grids::random_grid;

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
    s.attach_loop_closure(test_loop_closure()).unwrap();
    s.init(&layout(), &Pose2::IDENTITY).unwrap();
    assert!(s.loop_closure.is_some(), "init keeps the loop closure");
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
            // One or both active submaps: no scratch grid since the store is told the scan.
            assert!(n_targets == 1 || n_targets == 2, "{n_targets}");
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

fn observation(scan: &slam_core::Scan, step: u64, odometry: Pose2) -> (StepInfo, Observation<'_>) {
    let info = StepInfo {
        step,
        scan_index: step,
        stamp: step as f64,
    };
    let motion = slam_core::stages::MotionInput {
        step,
        stamp: step as f64,
        dt: 1.0,
        odometry,
        has_odometry: true,
        previous_motion: Pose2::IDENTITY,
        previous_dt: 1.0,
    };
    (
        info,
        Observation {
            scan: scan.view(),
            motion,
        },
    )
}

#[test]
fn nodes_take_their_cloud_and_odometry_from_what_the_store_is_told() {
    let mut s = SubmapGraphStore::new(SubmapParams::default());
    s.attach_loop_closure(test_loop_closure()).unwrap();
    s.init(&layout(), &Pose2::IDENTITY).unwrap();
    // Hits at 1, 2 and 3 m, one at 40 m (beyond the loop closure's max_range 30 m), a
    // no-return at 60 m.
    let (scan, _) = slam_core::Scan::from_readings(
        0.0,
        0,
        &Pose2::IDENTITY,
        0.0,
        0.5,
        0.0,
        50.0,
        &[1.0, 2.0, 3.0, 40.0, 60.0],
    );
    let (info, obs) = observation(&scan, 0, Pose2::IDENTITY);
    s.observe(&info, &obs).unwrap();
    s.update(&info, &[upd(Pose2::IDENTITY)]).unwrap();
    let cloud: Vec<(f64, f64)> = s.nodes[0].points.iter().map(|p| (p.x, p.y)).collect();
    assert_eq!(cloud.len(), 3, "{cloud:?}");
    assert!((cloud[0].0 - 1.0).abs() < 1e-6 && cloud[0].1.abs() < 1e-6);
    assert!((cloud[2].0 - 3.0 * 1.0f64.cos()).abs() < 1e-5, "{cloud:?}");
    // The tracker placed the robot 0.3 m on while the odometry says 0.5 m: the node's odometry
    // is the odometry, not predicted − pose.
    let (info, obs) = observation(&scan, 1, Pose2::new(0.5, 0.0, 0.0));
    s.observe(&info, &obs).unwrap();
    let moved = HypothesisUpdate {
        predicted: Pose2::new(0.3, 0.0, 0.0),
        ..upd(Pose2::new(0.3, 0.0, 0.0))
    };
    s.update(&info, &[moved]).unwrap();
    assert_eq!(s.nodes.len(), 2);
    assert_eq!(s.nodes[1].odometry, Some(Pose2::new(0.5, 0.0, 0.0)));
    // A step updated without being observed: a node without a cloud, and no odometry.
    let info = StepInfo {
        step: 2,
        scan_index: 2,
        stamp: 2.0,
    };
    s.update(&info, &[upd(Pose2::new(0.6, 0.0, 0.0))]).unwrap();
    assert_eq!(s.nodes.len(), 3);
    assert!(s.nodes[2].points.is_empty());
    assert_eq!(s.nodes[2].odometry, None);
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
}

/// Branch and bound over a prepared stack (depth 3, 0.3 m / 0.1 rad, bar 0.3), as the
/// `branch_and_bound` plugin with `score_tolerance = 0`, which this crate may not depend on.
struct TestSearch;

impl ScanMatcher for TestSearch {
    fn match_scan(
        &self,
        _: &slam_core::ScanView<'_>,
        _: &GridView<'_>,
        _: &Pose2,
        _: &MatchContext,
    ) -> Result<MatchResult> {
        Err(SlamError::new("a loop closure matches clouds"))
    }

    fn prepare(&self, map: &GridView<'_>) -> Result<Option<PreparedMap>> {
        let stack = PrecomputationStack::new(map, 0.1, 3);
        let bytes = stack.bytes();
        Ok(Some(PreparedMap::new(stack, bytes)))
    }

    fn match_cloud(
        &self,
        cloud: &[CloudPoint],
        _: &GridView<'_>,
        prepared: Option<&PreparedMap>,
        guess: &Pose2,
        _: &MatchContext,
    ) -> Result<MatchResult> {
        let stack = prepared
            .and_then(|p| p.downcast_ref::<PrecomputationStack>())
            .ok_or_else(|| SlamError::new("not prepared"))?;
        let o = BnbOptions {
            linear_search_window: 0.3,
            angular_search_window: 0.1,
            min_score: 0.3,
        };
        let (found, evaluations) = search_bnb(stack, &cloud_points(cloud), guess, &o);
        let (pose, score) = found.map_or((*guess, 0.0), |m| (m.pose, m.score));
        Ok(MatchResult {
            pose,
            score,
            initial_score: 0.0,
            log_likelihood: 0.0,
            evaluations: evaluations as u32,
        })
    }
}

/// Least squares anchored at the guess, the constraint builder's weights.
struct TestRefine;

impl ScanMatcher for TestRefine {
    fn match_scan(
        &self,
        _: &slam_core::ScanView<'_>,
        _: &GridView<'_>,
        _: &Pose2,
        _: &MatchContext,
    ) -> Result<MatchResult> {
        Err(SlamError::new("a loop closure matches clouds"))
    }

    fn match_cloud(
        &self,
        cloud: &[CloudPoint],
        map: &GridView<'_>,
        _: Option<&PreparedMap>,
        guess: &Pose2,
        _: &MatchContext,
    ) -> Result<MatchResult> {
        let ls = LsOptions {
            weights: LsWeights {
                occupied_space: 20.0,
                translation: 10.0,
                rotation: 1.0,
            },
            max_iterations: 10,
            unknown_probability: 0.1,
        };
        let r = match_least_squares(&cloud_points(cloud), map, (guess.x, guess.y), guess, &ls);
        Ok(MatchResult {
            pose: r.pose,
            score: 0.0,
            initial_score: 0.0,
            log_likelihood: 0.0,
            evaluations: r.iterations,
        })
    }
}

fn test_loop_closure() -> Arc<LoopClosure> {
    let params = LoopClosureParams {
        min_score: 0.3,
        ..Default::default()
    };
    Arc::new(
        LoopClosure::new(
            params,
            vec![
                (
                    "search".into(),
                    Box::new(TestSearch) as Box<dyn ScanMatcher>,
                ),
                ("refine".into(), Box::new(TestRefine)),
            ],
        )
        .unwrap(),
    )
}

/// Pair tasks on random grids (two submaps, twelve node clouds).
fn pair_tasks() -> (Vec<PairTask>, Arc<LoopClosure>) {
    let lc = test_loop_closure();
    let grids: Vec<Arc<TiledGrid>> = (0..2).map(|s| Arc::new(random_grid(20 + s))).collect();
    let prepared: Vec<Arc<PreparedMaps>> = grids
        .iter()
        .map(|g| Arc::new(lc.prepare(&g.view()).unwrap()))
        .collect();
    let tasks = (0..12)
        .map(|k| {
            let mut rng = stream(k as u64, &[3]);
            let points: Vec<CloudPoint> = (0..30)
                .map(|_| CloudPoint {
                    x: 3.0 * uniform01(&mut rng) - 1.5,
                    y: 3.0 * uniform01(&mut rng) - 1.5,
                })
                .collect();
            PairTask {
                node: k,
                submap: k % 2,
                prepared: Arc::clone(&prepared[k % 2]),
                grid: Arc::clone(&grids[k % 2]),
                points: Arc::new(points),
                submap_local: Pose2::new(0.2, -0.1, 0.0),
                initial: Pose2::new(0.05 * k as f64, -0.1, 0.02 * k as f64),
                global: None,
            }
        })
        .collect();
    (tasks, lc)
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
    let (tasks, lc) = pair_tasks();
    let in_place: Vec<PairMatch> = tasks.iter().map(|t| match_pair(t, &lc).unwrap()).collect();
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
        let batch = Batch::new(tasks, Arc::clone(&lc));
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
        &Batch::new(tasks_e, Arc::clone(&lc)).wait()
    ));
    // Several batches released together, their pairs (alternating between two submaps) taken
    // by submap: each batch still joins in its own pair order, now or after the pool ran.
    for pause in [0, 200] {
        let (mut tasks_f, ..) = pair_tasks();
        let mut batches = Vec::new();
        while !tasks_f.is_empty() {
            let rest = tasks_f.split_off(tasks_f.len().min(5));
            batches.push(Batch::new(
                std::mem::replace(&mut tasks_f, rest),
                Arc::clone(&lc),
            ));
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
    fn explode(t: &PairTask, lc: &LoopClosure) -> std::result::Result<PairMatch, String> {
        if t.node == 7 {
            panic!("pair 7 exploded");
        }
        match_pair(t, lc)
    }
    let (tasks, lc) = pair_tasks();
    let batch = Batch::with_match(tasks, lc, explode);
    release(std::slice::from_ref(&batch));
    let err = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| batch.wait()))
        .expect_err("the join must fail");
    assert_eq!(slam_core::error::panic_message(&*err), "pair 7 exploded");
}

#[test]
fn a_matcher_error_in_a_background_match_is_raised_at_the_join_naming_the_step() {
    let (mut tasks, lc) = pair_tasks();
    // A map prepared by no step: the search step refuses it.
    tasks[3].prepared = Arc::new(PreparedMaps::default());
    let batch = Batch::new(tasks, lc);
    let err = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| batch.wait()))
        .expect_err("the join must fail");
    let msg = slam_core::error::panic_message(&*err);
    assert!(msg.contains("prepared for 0 loop-closure steps"), "{msg}");
}

/// A statistic the store reports.
fn stat(s: &SubmapGraphStore, k: &str) -> f64 {
    s.stats()
        .into_iter()
        .find(|(n, _)| n == k)
        .map(|(_, v)| v)
        .unwrap()
}

/// Drives 6 m out and back along a line, each node writing a 1 m² patch of known cells
/// around it into its submaps, optimising (poses kept) every 4 nodes; returns the store.
fn out_and_back(fresh_submaps_count: u32) -> SubmapGraphStore {
    let mut s = SubmapGraphStore::new(SubmapParams {
        num_range_data: 3,
        optimize_every_n_nodes: 4,
        fresh_submaps_count,
        min_covered_area: 0.5,
        min_added_submaps_count: 2,
        ..Default::default()
    });
    s.init(&layout(), &Pose2::IDENTITY).unwrap();
    for i in 0..170u64 {
        let x = 0.07 * if i <= 85 { i } else { 170 - i } as f64;
        let pose = Pose2::new(x, 0.0, 0.0);
        s.update(&step(i, 0.1 * i as f64), &[upd(pose)]).unwrap();
        let (cx, cy) = ((x / 0.05).floor() as i32, 0);
        let keys: Vec<TileKey> = (-1..=(cx >> 5) + 1)
            .flat_map(|tx| (-1..=0).map(move |ty| TileKey { tx, ty }))
            .collect();
        for mut t in s.insertion_targets(&[keys]).unwrap() {
            for iy in cy - 10..cy + 10 {
                for ix in cx - 10..cx + 10 {
                    t.grid.cell_mut(ix, iy).expect("footprint")[0] = 0.9;
                }
            }
        }
        s.end_step(&step(i, 0.1 * i as f64)).unwrap();
        if let Some(g) = s.pose_graph() {
            let live = s.submaps.iter().filter(|m| !m.trimmed).count()
                + s.nodes.iter().filter(|n| !n.trimmed).count();
            assert_eq!(g.poses.len(), live);
            assert!(g.fixed[0] && g.fixed.iter().filter(|&&f| f).count() == 1);
            let report = OptimizeReport {
                poses: g.poses.clone(),
                ..Default::default()
            };
            s.apply_optimization(&report).unwrap();
        }
    }
    s.finish().unwrap();
    s
}

#[test]
fn the_overlapping_submaps_trimmer_removes_covered_submaps_with_their_own_nodes() {
    let off = out_and_back(0);
    assert!(off.submaps.iter().all(|m| !m.trimmed) && off.nodes.iter().all(|n| !n.trimmed));
    let on = out_and_back(1);
    let trimmed: Vec<usize> = (0..on.submaps.len())
        .filter(|&i| on.submaps[i].trimmed)
        .collect();
    eprintln!(
        "{} of {} submaps trimmed ({trimmed:?}), {} nodes, {} constraints; memory {} → {} B",
        trimmed.len(),
        on.submaps.len(),
        stat(&on, "nodes_trimmed"),
        stat(&on, "constraints_trimmed"),
        stat(&off, "memory_bytes"),
        stat(&on, "memory_bytes")
    );
    // The way back covers the way out: submaps of the way out go, none of the way back's
    // last ones (the freshest) does.
    assert!(trimmed.len() >= 3, "{trimmed:?}");
    assert!(trimmed.iter().all(|&i| i + 4 < on.submaps.len()));
    assert_eq!(stat(&on, "submaps_trimmed"), trimmed.len() as f64);
    assert!(stat(&on, "memory_bytes") < stat(&off, "memory_bytes"));
    for &i in &trimmed {
        let m = &on.submaps[i];
        assert!(m.finished && m.nodes.is_empty() && m.search.is_none());
        assert_eq!(m.grid.allocated_tiles(), 0);
    }
    // A node goes when every submap holding it went; no constraint names what went.
    for (n, node) in on.nodes.iter().enumerate() {
        let holders: Vec<usize> = off
            .constraints
            .iter()
            .filter(|c| c.kind == Kind::Intra && c.node == n)
            .map(|c| c.submap)
            .collect();
        assert_eq!(
            node.trimmed,
            holders.iter().all(|s| on.submaps[*s].trimmed),
            "node {n}, held by {holders:?}"
        );
    }
    assert!(on.nodes.iter().any(|n| n.trimmed));
    assert!(
        on.constraints
            .iter()
            .all(|c| !on.submaps[c.submap].trimmed && !on.nodes[c.node].trimmed)
    );
    assert_eq!(
        off.constraints.len() - on.constraints.len(),
        stat(&on, "constraints_trimmed") as usize
    );
    // Every scan is still reported, trimmed nodes' at their last pose.
    assert_eq!(on.trajectory(0).len(), 170);
    // The saved state of a trimmed graph round-trips, what was trimmed staying trimmed.
    let bytes = on.save_state().unwrap();
    let mut back = SubmapGraphStore::new(on.p.clone());
    back.init(&layout(), &Pose2::IDENTITY).unwrap();
    back.load_state(&bytes).unwrap();
    assert_eq!(back.save_state().unwrap(), bytes);
    let flags = |s: &SubmapGraphStore| {
        (
            s.submaps.iter().map(|m| m.trimmed).collect::<Vec<_>>(),
            s.nodes.iter().map(|n| n.trimmed).collect::<Vec<_>>(),
        )
    };
    assert_eq!(flags(&back), flags(&on));
    let g = back.final_pose_graph(0).unwrap();
    assert_eq!(
        g.poses.len(),
        flags(&on)
            .0
            .iter()
            .chain(&flags(&on).1)
            .filter(|t| !**t)
            .count()
    );
}

/// The submaps composed as one dense box over the whole map: per cell, the log-odds of every
/// submap in order and the last submap's layers (the composition as first written, kept here
/// as the reference for the tile-by-tile one).
fn compose_over_one_box(s: &SubmapGraphStore) -> TiledGrid {
    let defaults = s.defaults();
    let res = s.p.resolution;
    let mut out = TiledGrid::new(res, defaults.clone());
    let transform = |m: &Submap| m.global.compose(&m.local.inverse());
    let mut boxes = Vec::new();
    for m in &s.submaps {
        let (x0, y0, x1, y1) = m.grid.view().written_bounds().unwrap();
        let t = transform(m);
        let c = [(x0, y0), (x1, y0), (x0, y1), (x1, y1)].map(|(ix, iy)| {
            let (x, y) = t.transform_point(ix as f64 * res, iy as f64 * res);
            ((x / res).floor() as i32, (y / res).floor() as i32)
        });
        boxes.push((
            c.iter().map(|c| c.0).min().unwrap() - 1,
            c.iter().map(|c| c.1).min().unwrap() - 1,
            c.iter().map(|c| c.0).max().unwrap() + 2,
            c.iter().map(|c| c.1).max().unwrap() + 2,
        ));
    }
    let gx0 = boxes.iter().map(|b| b.0).min().unwrap();
    let gy0 = boxes.iter().map(|b| b.1).min().unwrap();
    let gx1 = boxes.iter().map(|b| b.2).max().unwrap();
    let gy1 = boxes.iter().map(|b| b.3).max().unwrap();
    let (w, h) = ((gx1 - gx0) as usize, (gy1 - gy0) as usize);
    let mut logodds = vec![0.0f32; w * h];
    let mut layers: Vec<Option<Vec<f32>>> = vec![None; w * h];
    for (m, &(bx0, by0, bx1, by1)) in s.submaps.iter().zip(&boxes) {
        let v = m.grid.view();
        let inv = transform(m).inverse();
        for iy in by0..by1 {
            for ix in bx0..bx1 {
                let (lx, ly) =
                    inv.transform_point((ix as f64 + 0.5) * res, (iy as f64 + 0.5) * res);
                let (cx, cy) = v.world_to_cell(lx, ly);
                let Some(cell) = v.cell(cx, cy).filter(|c| c[0] != defaults[0]) else {
                    continue;
                };
                let k = (iy - gy0) as usize * w + (ix - gx0) as usize;
                let p = cell[0].clamp(1e-3, 1.0 - 1e-3);
                logodds[k] += (p / (1.0 - p)).ln();
                layers[k] = Some(cell.to_vec());
            }
        }
    }
    let mut keys: Vec<TileKey> = (0..w * h)
        .filter(|&k| layers[k].is_some())
        .map(|k| TileKey {
            tx: (gx0 + (k % w) as i32) >> slam_core::grid::TILE_SHIFT,
            ty: (gy0 + (k / w) as i32) >> slam_core::grid::TILE_SHIFT,
        })
        .collect();
    keys.sort_unstable();
    keys.dedup();
    let mut view = out.view_mut(&keys);
    for k in 0..w * h {
        if let Some(l) = &layers[k] {
            let cell = view
                .cell_mut(gx0 + (k % w) as i32, gy0 + (k / w) as i32)
                .unwrap();
            cell.copy_from_slice(l);
            let o = logodds[k].exp();
            cell[0] = o / (1.0 + o);
        }
    }
    out
}

/// Five finished submaps of random two-layer grids at overlapping, rotated and offset poses,
/// some crossing tile borders off the grid's 32-cell lattice; the second layer says which
/// submap wrote a cell.
fn store_of_random_submaps() -> SubmapGraphStore {
    let mut s = SubmapGraphStore::new(SubmapParams::default());
    let layout = CellLayout {
        names: vec!["occupancy".into(), "hits".into()],
        defaults: vec![0.5, 0.0],
    };
    s.init(&layout, &Pose2::IDENTITY).unwrap();
    let poses = [
        (Pose2::new(0.0, 0.0, 0.0), Pose2::new(0.0, 0.0, 0.0)),
        (Pose2::new(1.3, 0.2, 0.0), Pose2::new(1.31, 0.17, 0.05)),
        (Pose2::new(2.5, -1.0, 0.0), Pose2::new(2.43, -1.12, 0.9)),
        (Pose2::new(-3.0, 4.0, 0.0), Pose2::new(-2.9, 4.2, -2.6)),
        (Pose2::new(0.4, 0.3, 0.0), Pose2::new(0.38, 0.33, 0.01)),
    ];
    for (i, (local, global)) in poses.into_iter().enumerate() {
        let values = random_grid(11 + i as u64);
        let mut grid = TiledGrid::new(0.05, layout.defaults.clone());
        let keys: Vec<TileKey> = values.view().written_tiles().map(|(k, _)| k).collect();
        let (src, mut dst) = (values.view(), grid.view_mut(&keys));
        for iy in -64..64 {
            for ix in -64..64 {
                let p = src.get(0, ix, iy);
                if p != 0.5 {
                    dst.cell_mut(ix, iy)
                        .unwrap()
                        .copy_from_slice(&[p, 1.0 + i as f32]);
                }
            }
        }
        s.submaps.push(Submap {
            local,
            global,
            grid,
            num_range_data: 1,
            finished: true,
            nodes: Vec::new(),
            search: None,
            freed: None,
            sampler: FixedRatioSampler::default(),
            trimmed: false,
        });
    }
    s
}

#[test]
fn the_tile_by_tile_composition_is_the_dense_one_bit_for_bit() {
    let s = store_of_random_submaps();
    let (tiles, reference) = (s.compose(s.submaps.len()), compose_over_one_box(&s));
    let (a, b) = (tiles.view(), reference.view());
    assert_eq!(a.geometry(), b.geometry());
    let written: Vec<_> = a.written_tiles().map(|(k, _)| k).collect();
    assert_eq!(
        written,
        b.written_tiles().map(|(k, _)| k).collect::<Vec<_>>()
    );
    assert!(written.len() > 40, "{} tiles", written.len());
    for ((key, x), (_, y)) in a.written_tiles().zip(b.written_tiles()) {
        let same = x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits());
        assert!(same, "tile {key:?} differs");
    }
    // The second layer is composed too: the last submap's where several overlap.
    let second: Vec<f32> = a
        .written_tiles()
        .flat_map(|(_, t)| t.chunks(2).map(|c| c[1]).collect::<Vec<_>>())
        .collect();
    assert!(second.contains(&5.0) && second.contains(&2.0));
}

#[test]
fn finish_frees_the_precomputations_and_reports_them_as_they_were() {
    let mut s = store_of_random_submaps();
    let lc = test_loop_closure();
    for sm in &mut s.submaps {
        let prepared = lc.prepare(&sm.grid.view()).unwrap();
        sm.search = Some((Arc::new(prepared), Arc::new(sm.grid.clone())));
    }
    let held = s.precomputation_bytes();
    assert!(held > 0);
    let memory = stat(&s, "memory_bytes");
    let map = s.compose(s.submaps.len());
    s.finish().unwrap();
    assert!(
        s.submaps
            .iter()
            .all(|m| m.search.is_none() && m.freed.is_none())
    );
    assert_eq!(s.precomputation_bytes(), 0);
    // The statistics describe the store at the end of input.
    assert_eq!(stat(&s, "precomputation_bytes"), held as f64);
    assert_eq!(stat(&s, "memory_bytes"), memory);
    // The map is composed from the grids, not the stacks: the same after.
    let after = s.compose(s.submaps.len());
    let tiles = |g: &TiledGrid| {
        g.view()
            .written_tiles()
            .map(|(k, t)| (k, t.iter().map(|v| v.to_bits()).collect::<Vec<_>>()))
            .collect::<Vec<_>>()
    };
    assert!(tiles(&map) == tiles(&after));
}
