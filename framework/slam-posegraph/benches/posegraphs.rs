//! Chordal initialisation + sparse pose adjustment on SE-Sync's objective + certificate, one
//! benchmark per file of `posegraphs/se-sync/`. The small files run by default; the large ones
//! (manhattan, city10000, ais2klinik, kitti_00/02/05) only with `SLAM_BENCH_LARGE=1`.

use criterion::{Criterion, criterion_group, criterion_main};
use slam_core::datasets::require_dataset;
use slam_posegraph::certificate::CertificateOptions;
use slam_posegraph::io::read_graph;
use slam_posegraph::solve::{Init, Objective, solve};
use slam_posegraph::spa::{RotationError, SpaSettings, SparsePoseAdjustment};

const SMALL: &[&str] = &["CSAIL", "intel", "kitti_06", "kitti_07", "kitti_09"];
const LARGE: &[&str] = &[
    "manhattan",
    "kitti_05",
    "kitti_00",
    "kitti_02",
    "city10000",
    "ais2klinik",
];

fn bench(c: &mut Criterion) {
    let large = std::env::var_os("SLAM_BENCH_LARGE").is_some();
    let names = SMALL.iter().chain(if large { LARGE } else { &[] });
    let mut group = c.benchmark_group("posegraph");
    group.sample_size(10);
    for name in names {
        let file = read_graph(&require_dataset(&format!("posegraphs/se-sync/{name}.g2o")))
            .expect("benchmark graph reads");
        let settings = SpaSettings {
            rotation_error: RotationError::Chordal,
            max_iterations: 500,
            function_tolerance: 1e-12,
            parameter_tolerance: 0.0,
            ..SpaSettings::default()
        };
        group.bench_function(*name, |b| {
            b.iter(|| {
                // A fresh optimizer each time: the symbolic analysis is part of the cost.
                let mut spa = SparsePoseAdjustment::new(settings.clone());
                let out = solve(
                    &file.graph,
                    file.has_vertices,
                    Init::Chordal,
                    Objective::SeSync,
                    &mut spa,
                    Some(&CertificateOptions::default()),
                )
                .expect("solve");
                assert!(out.certificate.is_some_and(|c| c.certified), "{name}");
                out.f
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
