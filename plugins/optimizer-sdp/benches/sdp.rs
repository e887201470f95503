//! The `sdp_relaxation` optimizer (relaxation + rounding + refinement + certificate) on the
//! graphs where it is practical on 2 cores: prefixes of intel (300 and 400 nodes) by default;
//! with `SLAM_BENCH_LARGE=1` also CSAIL and kitti_07 whole (≈30 s of CPU each per solve).
//! The local solve of the same files is `cargo bench -p slam-posegraph --bench posegraphs`.

use criterion::{Criterion, criterion_group, criterion_main};
use optimizer_sdp::{SdpRelaxation, SdpSettings};
use slam_core::datasets::require_dataset;
use slam_posegraph::certificate::CertificateOptions;
use slam_posegraph::io::{prefix, read_graph};
use slam_posegraph::solve::{Init, Objective, solve};

const SMALL: &[(&str, usize)] = &[("intel", 300), ("intel", 400)];
const LARGE: &[(&str, usize)] = &[("CSAIL", usize::MAX), ("kitti_07", usize::MAX)];

fn bench(c: &mut Criterion) {
    let large = std::env::var_os("SLAM_BENCH_LARGE").is_some();
    let cases = SMALL.iter().chain(if large { LARGE } else { &[] });
    let mut group = c.benchmark_group("posegraph_sdp");
    group.sample_size(10);
    for &(name, n) in cases {
        let file = read_graph(&require_dataset(&format!("posegraphs/se-sync/{name}.g2o")))
            .expect("benchmark graph reads");
        let graph = prefix(&file.graph, n);
        let id = if n == usize::MAX {
            name.to_string()
        } else {
            format!("{name}_{n}")
        };
        group.bench_function(&id, |b| {
            b.iter(|| {
                let mut sdp = SdpRelaxation::new(SdpSettings {
                    max_nodes: usize::MAX,
                    ..SdpSettings::default()
                });
                // The relaxation ignores the start; odometry is the cheapest to build.
                let out = solve(
                    &graph,
                    false,
                    Init::Odometry,
                    Objective::SeSync,
                    &mut sdp,
                    Some(&CertificateOptions::default()),
                )
                .expect("solve");
                assert!(out.certificate.is_some_and(|c| c.certified), "{id}");
                out.f
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
