//! Cost of GMapping's stages on a simulated office: one hill-climbing match (and one with the
//! heading recovery triggered), one insertion
//! into a hit-mean grid, one particle-store update with and without resampling (30 particles),
//! and a whole run of 300 scans. `cargo bench -p slam-tests --bench gmapping_stages`.

use cells_hit_mean::{HitMean, HitMeanParams};
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use mapstore_particles::{ParticleStore, ParticlesParams};
use matcher_hill_climbing::{HillClimbMatcher, HillClimbParams};
use slam_core::grid::TiledGrid;
use slam_core::stages::{
    CellModel, HypothesisUpdate, MapStore, MatchContext, ScanMatcher, StepInfo,
};
use slam_core::{Pose2, Scan};
use slam_tests::{pipeline, run, simulate};

fn bench(c: &mut Criterion) {
    let (log, gt) = simulate("office", 1, Some(300));
    let scans: Vec<Scan> = (0..log.scans.len()).map(|k| log.scan(k).0).collect();
    let cells = HitMean::new(HitMeanParams::default());
    let layout = cells.layout();
    let mut grid = TiledGrid::new(0.05, layout.defaults.clone());
    for (s, p) in scans.iter().zip(&gt).take(100).step_by(5) {
        let fp = cells.footprint(&s.view(), &p.pose, 0.05);
        cells
            .integrate(&mut grid.view_mut(&fp), &s.view(), &p.pose, 1.0)
            .unwrap();
    }
    let scan = scans[110].view();
    let truth = gt[110].pose;
    let matcher = HillClimbMatcher::new(HillClimbParams::default());
    let guess = Pose2::new(truth.x + 0.05, truth.y - 0.05, truth.theta + 0.03);
    let ctx = MatchContext {
        step: 0,
        hypothesis: 0,
    };
    c.bench_function("gmapping_hill_climb match (271 beams)", |b| {
        b.iter(|| {
            matcher
                .match_scan(&scan, &grid.view(), &guess, &ctx)
                .unwrap()
        })
    });
    // The heading recovery of pipelines/gmapping-heading-recovery.toml, triggered: a guess
    // 0.6 rad off, the climb, the heading search and the second climb.
    let recovering = HillClimbMatcher::new(HillClimbParams {
        recovery_score_ratio: 0.5,
        recovery_rotation: 0.8,
        ..Default::default()
    });
    let far = Pose2::new(truth.x + 0.05, truth.y - 0.05, truth.theta + 0.6);
    c.bench_function(
        "gmapping_hill_climb match with heading recovery, 0.6 rad off",
        |b| {
            b.iter(|| {
                recovering
                    .match_scan(&scan, &grid.view(), &far, &ctx)
                    .unwrap()
            })
        },
    );
    c.bench_function("hit_mean insert (footprint + integrate)", |b| {
        let mut g = grid.clone();
        b.iter(|| {
            let fp = cells.footprint(&scan, &truth, 0.05);
            cells
                .integrate(&mut g.view_mut(&fp), &scan, &truth, 1.0)
                .unwrap();
        })
    });

    // A store of 30 particles whose maps hold the office so far.
    let make_store = || {
        let mut s = ParticleStore::new(ParticlesParams::default(), 1);
        s.init(&layout, &gt[0].pose).unwrap();
        let info = StepInfo {
            step: 0,
            scan_index: 0,
            stamp: 0.0,
        };
        let u = vec![
            HypothesisUpdate {
                predicted: truth,
                pose: truth,
                quality: 1.0,
                matched: false,
                score: 0.0,
                log_likelihood: 0.0,
            };
            30
        ];
        s.update(&info, &u).unwrap();
        let fp = cells.footprint(&scan, &truth, 0.05);
        for mut t in s.insertion_targets(&vec![fp; 30]).unwrap() {
            cells.integrate(&mut t.grid, &scan, &truth, 1.0).unwrap();
        }
        s
    };
    let updates = |spread: f64| -> Vec<HypothesisUpdate> {
        (0..30)
            .map(|i| HypothesisUpdate {
                predicted: truth,
                pose: truth,
                quality: 1.0,
                matched: true,
                score: 0.0,
                log_likelihood: -spread * i as f64,
            })
            .collect()
    };
    let info = StepInfo {
        step: 1,
        scan_index: 1,
        stamp: 0.1,
    };
    for (name, spread) in [("without resampling", 0.0), ("with resampling", 100.0)] {
        c.bench_function(&format!("particles update + 30 insertions, {name}"), |b| {
            b.iter_batched(
                make_store,
                |mut s| {
                    s.update(&info, &updates(spread)).unwrap();
                    let fp = cells.footprint(&scan, &truth, 0.05);
                    for mut t in s.insertion_targets(&vec![fp; 30]).unwrap() {
                        cells.integrate(&mut t.grid, &scan, &truth, 1.0).unwrap();
                    }
                    s
                },
                BatchSize::SmallInput,
            )
        });
    }

    let mut group = c.benchmark_group("whole run");
    group.sample_size(10);
    group.bench_function("GMapping, 300 simulated scans", |b| {
        b.iter(|| run(&pipeline("gmapping.toml"), &[], &log, 1).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
