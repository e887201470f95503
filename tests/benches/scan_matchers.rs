//! Cost of the scan matchers any pipeline can use, on a map of 180 simulated office scans: one
//! `branch_and_bound` match (Cartographer's 7 m / 30° loop-closure window, and a 0.5 m / 30°
//! local one) from a guess 0.5 m and 20° off, its stack alone, one `correlative` match (0.1 m /
//! 20°) from a guess 5 cm and 0.1 rad off, and the chain `branch_and_bound` then
//! `least_squares`. `cargo bench -p slam-tests --bench scan_matchers`.

use criterion::{Criterion, criterion_group, criterion_main};
use matcher_branch_and_bound::{BranchAndBoundMatcher, BranchAndBoundParams};
use matcher_correlative::{CorrelativeMatcher, CorrelativeParams};
use matcher_least_squares::{LeastSquaresMatcher, LeastSquaresParams};
use slam_core::grid::TiledGrid;
use slam_core::stages::{CellModel, MatchContext, ScanMatcher};
use slam_core::{Pose2, Scan};
use slam_host::chain::ChainMatcher;
use slam_scanmatch::branch_and_bound::PrecomputationStack;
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
    let far = Pose2::new(
        truth.x + 0.4,
        truth.y - 0.3,
        truth.theta + 20f64.to_radians(),
    );
    let near = Pose2::new(truth.x + 0.05, truth.y - 0.03, truth.theta + 0.1);
    let ctx = MatchContext {
        step: 0,
        hypothesis: 0,
    };
    let wide = BranchAndBoundMatcher::new(BranchAndBoundParams::default()).unwrap();
    let local = BranchAndBoundMatcher::new(BranchAndBoundParams {
        linear_search_window: 0.5,
        ..Default::default()
    })
    .unwrap();
    for (name, m) in [
        ("branch_and_bound match (7 m, 30°)", &wide),
        ("branch_and_bound match (0.5 m, 30°)", &local),
    ] {
        c.bench_function(name, |b| {
            b.iter(|| m.match_scan(&scan, &grid.view(), &far, &ctx).unwrap())
        });
    }
    let points = local.points(&scan);
    let o = local.options();
    c.bench_function("branch_and_bound stack for one search (0.5 m, 30°)", |b| {
        b.iter(|| PrecomputationStack::for_search(&grid.view(), 0.1, 7, &points, &far, &o))
    });
    let correlative = CorrelativeMatcher::new(CorrelativeParams::default()).unwrap();
    c.bench_function("correlative match (0.1 m, 20°)", |b| {
        b.iter(|| {
            correlative
                .match_scan(&scan, &grid.view(), &near, &ctx)
                .unwrap()
        })
    });
    let chain = ChainMatcher::new(vec![
        (
            "branch_and_bound".into(),
            Box::new(local.clone()) as Box<dyn ScanMatcher>,
        ),
        (
            "least_squares".into(),
            Box::new(LeastSquaresMatcher::new(LeastSquaresParams::default()).unwrap()),
        ),
    ])
    .unwrap();
    c.bench_function(
        "chain branch_and_bound (0.5 m, 30°) → least_squares",
        |b| b.iter(|| chain.match_scan(&scan, &grid.view(), &far, &ctx).unwrap()),
    );
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
