//! Cost of tinySLAM's stages on a simulated office: one Monte-Carlo match, one insertion with
//! each cell model, and a whole run of 200 scans. `cargo bench -p slam-tests`.

use criterion::{Criterion, criterion_group, criterion_main};
use slam_core::Scan;
use slam_core::grid::TiledGrid;
use slam_core::stages::{CellModel, MatchContext, ScanMatcher};
use slam_tests::{pipeline, run, simulate};

fn bench(c: &mut Criterion) {
    let (log, gt) = simulate("office", 1, Some(200));
    let scans: Vec<Scan> = (0..log.scans.len()).map(|k| log.scan(k).0).collect();

    let blend = cells_tinyslam::TinySlamBlend::new(cells_tinyslam::BlendParams::default());
    let mean = cells_tinyslam::MeanProbability::new(cells_tinyslam::MeanParams::default());
    // A map built at the true poses, to match against.
    let layout = blend.layout();
    let mut grid = TiledGrid::new(0.05, layout.defaults.clone());
    for (s, p) in scans.iter().zip(&gt).take(100) {
        let fp = blend.footprint(&s.view(), &p.pose, 0.05);
        blend
            .integrate(&mut grid.view_mut(&fp), &s.view(), &p.pose, 1.0)
            .unwrap();
    }
    let scan = scans[150].view();
    let truth = gt[150].pose;

    let matcher = matcher_monte_carlo::MonteCarloMatcher::new(
        matcher_monte_carlo::MonteCarloParams::default(),
        1,
    )
    .unwrap();
    let guess = slam_core::Pose2::new(truth.x + 0.05, truth.y - 0.05, truth.theta + 0.03);
    c.bench_function("monte_carlo match (271 beams, 1000 failures)", |b| {
        let mut step = 0;
        b.iter(|| {
            step += 1;
            matcher
                .match_scan(
                    &scan,
                    &grid.view(),
                    &guess,
                    &MatchContext {
                        step,
                        hypothesis: 0,
                    },
                )
                .unwrap()
        })
    });
    // The speculative batches: their size against rayon's cost per batch (the result is the
    // same for every size and thread count; docs/performance.md has the measurement).
    let mut group = c.benchmark_group("monte_carlo batch");
    for (batch, parallel) in [
        (matcher_monte_carlo::BATCH, false),
        (64, true),
        (128, true),
        (256, true),
        (512, true),
        (1024, true),
    ] {
        let m = matcher.clone().with_batches(batch, parallel);
        let name = if parallel {
            format!("{batch}, parallel")
        } else {
            format!("{batch}, calling thread")
        };
        group.bench_function(&name, |b| {
            let mut step = 0;
            b.iter(|| {
                step += 1;
                m.match_scan(
                    &scan,
                    &grid.view(),
                    &guess,
                    &MatchContext {
                        step,
                        hypothesis: 0,
                    },
                )
                .unwrap()
            })
        });
    }
    group.finish();
    for (name, model) in [
        ("tinyslam_blend", &blend as &dyn CellModel),
        ("mean_probability", &mean as &dyn CellModel),
    ] {
        let mut g = TiledGrid::new(0.05, model.layout().defaults);
        c.bench_function(&format!("{name} insert (footprint + integrate)"), |b| {
            b.iter(|| {
                let fp = model.footprint(&scan, &truth, 0.05);
                model
                    .integrate(&mut g.view_mut(&fp), &scan, &truth, 1.0)
                    .unwrap();
            })
        });
    }
    let mut group = c.benchmark_group("whole run");
    group.sample_size(10);
    group.bench_function("tinySLAM, 200 simulated scans", |b| {
        b.iter(|| run(&pipeline("tinyslam.toml"), &[], &log, 1).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
