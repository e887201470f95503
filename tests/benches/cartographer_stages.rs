//! Cost of Cartographer's stages on a simulated office: one least-squares match (with and
//! without the real-time correlative search), the correlative search alone, one odds insertion, one precomputation stack,
//! one branch-and-bound search, and one pose-graph optimisation of a simulated loop.
//! `cargo bench -p slam-tests --bench cartographer_stages`.

use criterion::{Criterion, criterion_group, criterion_main};
use slam_core::grid::TiledGrid;
use slam_core::stages::{CellModel, MatchContext, Optimizer, ScanMatcher};
use slam_core::{Pose2, Scan};
use slam_scanmatch::branch_and_bound::{BnbOptions, PrecomputationStack, match_bnb};
use slam_tests::simulate;

fn bench(c: &mut Criterion) {
    let (log, gt) = simulate("office", 1, Some(200));
    let scans: Vec<Scan> = (0..log.scans.len()).map(|k| log.scan(k).0).collect();
    let cells = cells_odds::ProbabilityOdds::new(cells_odds::OddsParams::default()).unwrap();
    let mut grid = TiledGrid::new(0.05, cells.layout().defaults.clone());
    for (s, p) in scans.iter().zip(&gt).take(180) {
        let fp = cells.footprint(&s.view(), &p.pose, 0.05);
        cells
            .integrate(&mut grid.view_mut(&fp), &s.view(), &p.pose, 1.0)
            .unwrap();
    }
    let scan = scans[150].view();
    let truth = gt[150].pose;
    let guess = Pose2::new(truth.x + 0.03, truth.y - 0.03, truth.theta + 0.02);
    let ctx = MatchContext {
        step: 0,
        hypothesis: 0,
    };
    for rtcsm in [false, true] {
        let m = matcher_least_squares::LeastSquaresMatcher::new(
            matcher_least_squares::LeastSquaresParams {
                use_online_correlative_scan_matching: rtcsm,
                ..Default::default()
            },
        )
        .unwrap();
        let name = if rtcsm {
            "least_squares match with real-time correlative search"
        } else {
            "least_squares match"
        };
        c.bench_function(name, |b| {
            b.iter(|| m.match_scan(&scan, &grid.view(), &guess, &ctx).unwrap())
        });
    }
    // The correlative search alone, at the pipeline's window: 25 offsets per rotation, the
    // rotations from the cloud's farthest point.
    let ls = matcher_least_squares::LeastSquaresMatcher::new(Default::default()).unwrap();
    let cloud = ls.points(&scan);
    let co = slam_scanmatch::correlative::CorrelativeOptions {
        linear_search_window: 0.1,
        angular_search_window: 20f64.to_radians(),
        translation_delta_cost_weight: 0.1,
        rotation_delta_cost_weight: 0.1,
        unknown_probability: 0.1,
    };
    c.bench_function("real-time correlative search (0.1 m, 20°)", |b| {
        b.iter(|| {
            slam_scanmatch::correlative::correlative_search(&cloud, &grid.view(), &guess, &co)
        })
    });
    c.bench_function("probability_odds footprint + insertion", |b| {
        b.iter(|| {
            let mut g = TiledGrid::new(0.05, vec![0.5]);
            let fp = cells.footprint(&scan, &truth, 0.05);
            cells
                .integrate(&mut g.view_mut(&fp), &scan, &truth, 1.0)
                .unwrap();
            g
        })
    });
    c.bench_function("precomputation stack (depth 7)", |b| {
        b.iter(|| PrecomputationStack::new(&grid.view(), 0.1, 7))
    });
    let stack = PrecomputationStack::new(&grid.view(), 0.1, 7);
    let points: Vec<(f64, f64)> = slam_scanmatch::filter::adaptive_voxel_filter(
        &scan
            .hits()
            .map(|b| {
                let (x, y) = scan.end_point(b);
                (x as f64, y as f64)
            })
            .collect::<Vec<_>>(),
        &slam_scanmatch::filter::AdaptiveVoxel {
            max_length: 0.9,
            min_num_points: 100,
            max_range: 50.0,
        },
    );
    let far = Pose2::new(truth.x + 1.5, truth.y - 1.0, truth.theta + 0.2);
    let o = BnbOptions {
        linear_search_window: 7.0,
        angular_search_window: std::f64::consts::FRAC_PI_6,
        min_score: 0.55,
    };
    c.bench_function("branch-and-bound search (7 m, 30°, depth 7)", |b| {
        b.iter(|| match_bnb(&stack, &points, &far, &o))
    });

    // One optimisation of the simulated loop's final graph.
    let (log, _) = simulate("loop", 5, None);
    let (p, registry) = slam_tests::resolve(
        &slam_tests::pipeline("cartographer.toml"),
        &["optimizer.plugin=none"],
    )
    .unwrap();
    let mut stages = slam_tests::build(&p, &registry, 1, |s| s).unwrap();
    slam_engine::run(&log, &mut stages, None).unwrap();
    stages.map_store.finish().unwrap();
    let graph = stages.map_store.pose_graph().expect("a final graph");
    let mut opt = slam_posegraph::spa::SparsePoseAdjustment::new(Default::default());
    c.bench_function("sparse pose adjustment of the loop's graph", |b| {
        b.iter(|| opt.optimize(&graph.view()).unwrap())
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
