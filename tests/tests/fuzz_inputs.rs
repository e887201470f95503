//! Mutation fuzzing of every reader, seeded with the real files: ROS1 bags, MCAP, CARMEN logs,
//! g2o/TORO pose graphs, TOML pipelines and sweep files. Each mutated input must be read or
//! refused with a one-line error: no panic, no line break in the error, no hang, and (the
//! process runs under an address-space limit) no unbounded allocation.
//!
//! CI runs each target for `SLAM_FUZZ_SECONDS` (default 8 s); run longer with e.g.
//! `SLAM_FUZZ_SECONDS=3600 cargo test --release -p slam-tests --test fuzz_inputs`. The mutations
//! come from a seeded generator (`SLAM_FUZZ_SEED`, default 1), so a failure names the seed and
//! iteration that reproduce it, and the input is kept in `target/fuzz-failures/`.

use std::io::Read;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use slam_core::datasets::require_dataset;
use slam_tests::repo_root;

/// What one input may take at most: a reader that takes longer is hanging.
const MAX_SECONDS_PER_INPUT: f64 = 20.0;

fn budget() -> Duration {
    let s = std::env::var("SLAM_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or(8.0);
    Duration::from_secs_f64(s)
}

fn fuzz_seed() -> u64 {
    std::env::var("SLAM_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1)
}

/// A 6 GiB address-space limit for this test process: an input that makes a reader allocate
/// without bound aborts the test instead of exhausting the machine.
fn limit_memory() {
    let limit = 6u64 << 30;
    let rl = libc::rlimit {
        rlim_cur: limit,
        rlim_max: limit,
    };
    // SAFETY: setrlimit with a valid struct; lowering the soft and hard limit is allowed.
    unsafe {
        libc::setrlimit(libc::RLIMIT_AS, &rl);
    }
}

/// Values that break naive readers, put in place of numbers.
const HOSTILE_NUMBERS: [&str; 12] = [
    "1e39",
    "-1e308",
    "1e999",
    "nan",
    "inf",
    "-inf",
    "0",
    "-0",
    "99999999999999999999999",
    "4294967296",
    "1e-320",
    "",
];

fn mutate_bytes(rng: &mut ChaCha8Rng, seed: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    let n = b.len().max(1);
    match rng.random_range(0..6u32) {
        // A few flipped bytes.
        0 => {
            for _ in 0..rng.random_range(1..8usize) {
                let k = rng.random_range(0..n);
                if let Some(x) = b.get_mut(k) {
                    *x ^= 1 << rng.random_range(0..8u32);
                }
            }
        }
        // A run of random bytes.
        1 => {
            let k = rng.random_range(0..n);
            for i in k..(k + rng.random_range(1..64usize)).min(b.len()) {
                b[i] = rng.random();
            }
        }
        // A 32-bit field set to an extreme (sizes, counts, lengths).
        2 => {
            let k = rng.random_range(0..n.saturating_sub(4).max(1));
            let v: u32 = [0, 1, u32::MAX, u32::MAX / 2, 0x7fff_ffff, rng.random()]
                [rng.random_range(0..6usize)];
            for (i, x) in v.to_le_bytes().into_iter().enumerate() {
                if let Some(y) = b.get_mut(k + i) {
                    *y = x;
                }
            }
        }
        // Cut anywhere.
        3 => b.truncate(rng.random_range(0..n)),
        // A slice repeated or removed.
        4 => {
            let k = rng.random_range(0..n);
            let len = rng.random_range(1..4096usize).min(b.len() - k.min(b.len()));
            let part: Vec<u8> = b[k.min(b.len())..(k + len).min(b.len())].to_vec();
            if rng.random() {
                b.splice(k.min(b.len())..k.min(b.len()), part);
            } else {
                b.drain(k.min(b.len())..(k + len).min(b.len()));
            }
        }
        // Several of the above.
        _ => {
            for _ in 0..3 {
                b = mutate_bytes(rng, &b);
            }
        }
    }
    b
}

/// Text mutations: hostile numbers in place of numbers, lines dropped or repeated, and the
/// byte mutations.
fn mutate_text(rng: &mut ChaCha8Rng, seed: &str) -> Vec<u8> {
    if rng.random_range(0..4u32) == 0 {
        return mutate_bytes(rng, seed.as_bytes());
    }
    let mut lines: Vec<String> = seed.lines().map(str::to_owned).collect();
    if lines.is_empty() {
        return Vec::new();
    }
    for _ in 0..rng.random_range(1..6usize) {
        let i = rng.random_range(0..lines.len());
        match rng.random_range(0..4u32) {
            0 | 1 => {
                let mut tokens: Vec<String> = lines[i].split(' ').map(str::to_owned).collect();
                let numeric: Vec<usize> = (0..tokens.len())
                    .filter(|&t| tokens[t].parse::<f64>().is_ok())
                    .collect();
                if !numeric.is_empty() {
                    let t = numeric[rng.random_range(0..numeric.len())];
                    tokens[t] =
                        HOSTILE_NUMBERS[rng.random_range(0..HOSTILE_NUMBERS.len())].to_owned();
                    lines[i] = tokens.join(" ");
                }
            }
            2 => {
                lines.remove(i);
                if lines.is_empty() {
                    break;
                }
            }
            _ => {
                let l = lines[i].clone();
                lines.insert(i, l);
            }
        }
    }
    (lines.join("\n") + "\n").into_bytes()
}

/// Runs `read` on mutations of each seed until the budget is spent; panics (the test fails)
/// on the first input that makes it panic, hang or give a multi-line error.
fn fuzz(
    target: &str,
    seeds: &[(String, Vec<u8>)],
    text: bool,
    read: impl Fn(&[u8]) -> Result<(), String>,
) {
    limit_memory();
    let quiet = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut rng = ChaCha8Rng::seed_from_u64(fuzz_seed() ^ target.len() as u64);
    let start = Instant::now();
    let (mut runs, mut refused) = (0usize, 0usize);
    let mut failure = None;
    'outer: while start.elapsed() < budget() {
        for (name, seed) in seeds {
            let input = if text {
                mutate_text(&mut rng, &String::from_utf8_lossy(seed))
            } else {
                mutate_bytes(&mut rng, seed)
            };
            let t = Instant::now();
            let outcome = catch_unwind(AssertUnwindSafe(|| read(&input)));
            let took = t.elapsed().as_secs_f64();
            runs += 1;
            let problem = match outcome {
                Err(p) => Some(format!(
                    "panicked: {}",
                    slam_core::error::panic_message(&*p)
                )),
                Ok(Err(e)) if e.trim().contains('\n') => Some(format!("a multi-line error: {e}")),
                Ok(Err(_)) => {
                    refused += 1;
                    None
                }
                Ok(Ok(())) => None,
            }
            .or_else(|| (took > MAX_SECONDS_PER_INPUT).then(|| format!("took {took:.1} s")));
            if let Some(p) = problem {
                let dir = repo_root().join("target/fuzz-failures");
                let _ = std::fs::create_dir_all(&dir);
                let kept = dir.join(format!("{target}-{runs}"));
                let _ = std::fs::write(&kept, &input);
                failure = Some(format!(
                    "{target}: a mutation of {name} (SLAM_FUZZ_SEED={}, input {runs}, kept in {}) {p}",
                    fuzz_seed(),
                    kept.display()
                ));
                break 'outer;
            }
            if start.elapsed() >= budget() {
                break 'outer;
            }
        }
    }
    std::panic::set_hook(quiet);
    if let Some(f) = failure {
        panic!("{f}");
    }
    eprintln!("{target}: {runs} inputs, {refused} refused, none broke the reader");
    assert!(runs > 0);
}

fn file(relative: &str) -> (String, Vec<u8>) {
    let p = require_dataset(relative);
    (relative.to_owned(), std::fs::read(&p).unwrap())
}

fn gunzipped(relative: &str, max_lines: usize) -> (String, Vec<u8>) {
    let p = require_dataset(relative);
    let mut text = String::new();
    flate2::read::GzDecoder::new(std::fs::File::open(p).unwrap())
        .read_to_string(&mut text)
        .unwrap();
    let head: Vec<&str> = text.lines().take(max_lines).collect();
    (relative.to_owned(), (head.join("\n") + "\n").into_bytes())
}

/// Reads a log the way `slam run` does: the reader, then its detections and corrections.
fn read_log(input: &[u8], name: &str) -> Result<(), String> {
    let dir = tempfile::tempdir().unwrap();
    let path: PathBuf = dir.path().join(name);
    std::fs::write(&path, input).unwrap();
    let opts = slam_io::ReadOptions::default();
    let mut log = slam_io::read_raw(&path, &opts).map_err(|e| e.to_string())?;
    slam_io::prepare(&mut log, &opts).map_err(|e| e.to_string())
}

#[test]
fn ros1_bags() {
    let seeds = [
        file("bags/ccny_laser_scan_matcher_demo.bag"),
        file("bags/benchmark/aces.orig.bag"),
    ];
    fuzz("ros1", &seeds, false, |b| read_log(b, "f.bag"));
}

#[test]
fn mcap_files() {
    let seeds = [file("bags/derived/aces_ros2/aces_ros2.mcap")];
    fuzz("mcap", &seeds, false, |b| read_log(b, "f.mcap"));
}

#[test]
fn carmen_logs() {
    let seeds = [
        gunzipped("carmen/corrected/orebro-corrected.log.gz", 600),
        gunzipped("derived/aces.from-bag.log.gz", 600),
        gunzipped("carmen/corrected/belgioioso-corrected.log.gz", 600),
    ];
    fuzz("carmen", &seeds, true, |b| read_log(b, "f.log"));
}

#[test]
fn pose_graphs() {
    let seeds = [
        file("posegraphs/gtsam/pose2example.txt"),
        file("posegraphs/carlone/INTEL_P_toro.graph"),
        file("posegraphs/se-sync/CSAIL.g2o"),
    ];
    fuzz("g2o", &seeds, true, |b| {
        let text = String::from_utf8_lossy(b);
        slam_posegraph::io::parse_graph(&text)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
}

fn repo_files(dir: &str) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(repo_root().join(dir))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .map(|p| (p.display().to_string(), std::fs::read(&p).unwrap()))
        .collect();
    v.sort();
    v
}

#[test]
fn pipelines() {
    let seeds = repo_files("pipelines");
    // Beside copies of the shipped pipelines, so that `extends` finds what it names.
    let copy = tempfile::tempdir().unwrap();
    for (path, bytes) in &seeds {
        let name = std::path::Path::new(path).file_name().unwrap();
        std::fs::write(copy.path().join(name), bytes).unwrap();
    }
    let fuzzed = copy.path().join("fuzzed.toml");
    let located = format!("{}:", fuzzed.display());
    fuzz("pipeline", &seeds, true, |b| {
        std::fs::write(&fuzzed, b).unwrap();
        // A pipeline's errors are all reported, one located line each (`file:line:col:`).
        slam_tests::resolve(&fuzzed, &[]).map(|_| ()).map_err(|e| {
            if e.lines().all(|l| l.starts_with(&located)) {
                e.lines().collect::<Vec<_>>().join("; ")
            } else {
                e
            }
        })
    });
}

#[test]
fn sweep_files() {
    let seeds = repo_files("pipelines/sweeps");
    let dir = repo_root().join("pipelines/sweeps");
    fuzz("sweep", &seeds, true, |b| {
        let text = String::from_utf8_lossy(b);
        slam_sweep::parse_sweep(&dir.join("fuzzed.toml"), &text).map(|s| {
            let _ = slam_sweep::plan(&s);
        })
    });
}

/// The harness finds what it is for: a reader that panics on a hostile number is caught.
#[test]
#[should_panic(expected = "panicked: no such number")]
fn the_harness_catches_a_panicking_reader() {
    let seeds = [("numbers".to_owned(), b"EDGE 1 2 3.0\n".to_vec())];
    fuzz("selftest", &seeds, true, |b| {
        let text = String::from_utf8_lossy(b);
        if text
            .split_whitespace()
            .any(|t| t == "nan" || t == "inf" || t == "1e39")
        {
            panic!("no such number");
        }
        Ok(())
    });
}
