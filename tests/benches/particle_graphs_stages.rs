//! Cost of the particle-graphs hybrid (`pipelines/hybrids/particle-submap-graphs.toml`) against
//! its one-graph counterpart: whole runs of 300 simulated office scans with 1, 4 and 8
//! particles, each carrying a submap graph, and Cartographer+HC (the same matcher, cells and
//! back end in one graph). `cargo bench -p slam-tests --bench particle_graphs_stages`.

use criterion::{Criterion, criterion_group, criterion_main};
use slam_tests::{pipeline, run, simulate};

fn bench(c: &mut Criterion) {
    let (log, _) = simulate("office", 1, Some(300));
    let mut group = c.benchmark_group("whole run, 300 office scans");
    group.sample_size(10);
    for particles in [1, 4, 8] {
        let set = format!("map_store.particles={particles}");
        group.bench_function(format!("particle graphs, {particles} particles"), |b| {
            b.iter(|| {
                run(
                    &pipeline("hybrids/particle-submap-graphs.toml"),
                    &[&set],
                    &log,
                    1,
                )
                .unwrap()
            })
        });
    }
    group.bench_function("Cartographer+HC (one graph)", |b| {
        b.iter(|| {
            run(
                &pipeline("hybrids/cartographer-hill-climbing.toml"),
                &[],
                &log,
                1,
            )
            .unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
