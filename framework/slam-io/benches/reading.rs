//! Reading the benchmark bags as `slam run` does (`read_log`: the container, the messages and
//! the input detections) and the scan-delay estimate on Intel. `slam inspect LOG` prints the
//! same two times for one read; these are their distributions.

use criterion::{Criterion, criterion_group, criterion_main};
use slam_core::datasets::require_dataset;
use slam_io::scan_delay::{DelayOptions, estimate_scan_delay};
use slam_io::{ReadOptions, read_log};

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("reading");
    group.sample_size(10);
    for name in ["intel", "aces", "fr079"] {
        let path = require_dataset(&format!("bags/benchmark/{name}.orig.bag"));
        group.bench_function(format!("read_log/{name}"), |b| {
            b.iter(|| read_log(&path, &ReadOptions::default()).expect("the bag reads"))
        });
    }
    let path = require_dataset("bags/benchmark/intel.orig.bag");
    let log = read_log(&path, &ReadOptions::as_recorded()).expect("the bag reads");
    group.bench_function("scan_delay/intel", |b| {
        b.iter(|| estimate_scan_delay(&log, &DelayOptions::default()).expect("intel estimates"))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
