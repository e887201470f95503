//! Bags and MCAP files cut off (a recording stopped by a crash, an incomplete copy) are read up
//! to where they are intact: the scans read are the first scans of the whole file, as many as
//! the cut leaves whole, and a note says where the file ends and how much was read.

use slam_core::datasets::require_dataset;
use slam_io::{Detect, LaserScan, Log, ReadOptions, read_log};
use std::path::{Path, PathBuf};

/// In recording order (ROS1 `header.seq`), so that a cut bag's scans are a prefix of the whole
/// bag's even where Intel's stamps are out of order (late deliveries).
fn recording_order() -> ReadOptions {
    ReadOptions {
        acquisition_order: Detect::On,
        ..ReadOptions::as_recorded()
    }
}

fn read(p: &Path, opts: &ReadOptions) -> Log {
    read_log(p, opts).unwrap_or_else(|e| panic!("{e}"))
}

/// Everything a scan holds but the acquisition time, which is estimated from the stamps that
/// follow it (and so differs near the cut).
fn same_scan(a: &LaserScan, b: &LaserScan) -> bool {
    a.stamp == b.stamp
        && a.angle_min == b.angle_min
        && a.angle_increment == b.angle_increment
        && a.range_min == b.range_min
        && a.range_max == b.range_max
        && a.ranges == b.ranges
}

fn cut_note(log: &Log) -> Option<&String> {
    log.notes.iter().find(|n| n.contains("is cut off at byte"))
}

/// Reads `bytes[..cut]` from a temporary copy; checks that its scans are the first scans of
/// `full` and its odometry the first odometry poses, and that the note gives the cut and the
/// figures read. Returns the log.
fn read_cut(
    dir: &Path,
    name: &str,
    bytes: &[u8],
    cut: usize,
    full: &Log,
    opts: &ReadOptions,
) -> Log {
    let p = dir.join(name);
    std::fs::write(&p, &bytes[..cut]).unwrap();
    let log = read(&p, opts);
    let n = log.scans.len();
    assert!(n > 0 && n <= full.scans.len(), "cut at {cut}: {n} scans");
    for (k, (a, b)) in log.scans.iter().zip(&full.scans).enumerate() {
        assert!(
            same_scan(a, b),
            "cut at {cut}: scan {k} differs from the whole file's"
        );
    }
    assert!(log.odometry.len() <= full.odometry.len());
    for (a, b) in log.odometry.iter().zip(&full.odometry) {
        assert_eq!((a.pose, a.speed), (b.pose, b.speed), "cut at {cut}");
    }
    let note = cut_note(&log).unwrap_or_else(|| panic!("cut at {cut}: no note in {:?}", log.notes));
    let span = log
        .scans
        .iter()
        .map(|s| s.stamp)
        .fold(f64::NEG_INFINITY, f64::max)
        - log
            .scans
            .iter()
            .map(|s| s.stamp)
            .fold(f64::INFINITY, f64::min);
    assert!(
        note.contains(&format!("cut off at byte {cut} "))
            && note.contains(&format!("{n} scans over the first {span:.1} s")),
        "{note}"
    );
    log
}

/// A ROS1 record: where it starts, its op, where its data starts and where it ends.
#[derive(Clone, Copy, Debug)]
struct Rec {
    pos: usize,
    op: u8,
    data: usize,
    end: usize,
}

fn u32_at(b: &[u8], at: usize) -> usize {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap()) as usize
}

/// The records of `buf` from `pos` on (a bag after its magic, or a chunk's data).
fn records(buf: &[u8], mut pos: usize) -> Vec<Rec> {
    let mut v = Vec::new();
    while pos < buf.len() {
        let hlen = u32_at(buf, pos);
        let header = &buf[pos + 4..pos + 4 + hlen];
        let (mut op, mut count) = (0, 0);
        let mut h = 0;
        while h < header.len() {
            let flen = u32_at(header, h);
            let field = &header[h + 4..h + 4 + flen];
            if let Some(o) = field.strip_prefix(b"op=") {
                op = o[0];
            }
            if let Some(c) = field.strip_prefix(b"count=") {
                count = u32_at(c, 0);
            }
            h += 4 + flen;
        }
        let data = pos + 4 + hlen + 4;
        // Index data holds 12 bytes an entry, whatever an old writer declared (the ccny bag).
        let end = if op == OP_INDEX {
            data + 12 * count
        } else {
            data + u32_at(buf, pos + 4 + hlen)
        };
        v.push(Rec { pos, op, data, end });
        pos = end;
    }
    v
}

const OP_MSG: u8 = 0x02;
const OP_CHUNK: u8 = 0x05;
const OP_INDEX: u8 = 0x04;

fn chunks(bag: &[u8]) -> Vec<Rec> {
    records(bag, 13)
        .into_iter()
        .filter(|r| r.op == OP_CHUNK)
        .collect()
}

#[test]
fn cut_intel_bag_reads_the_scans_before_the_cut() {
    let src = require_dataset("bags/benchmark/intel.orig.bag");
    let bytes = std::fs::read(&src).unwrap();
    let opts = recording_order();
    let full = read(&src, &opts);
    assert_eq!(full.scans.len(), 13631);
    assert!(cut_note(&full).is_none(), "{:?}", full.notes);
    let chunks = chunks(&bytes);
    let at = |f: f64| (bytes.len() as f64 * f) as usize;
    let a = chunks[chunks.len() / 3];
    let b = chunks[2 * chunks.len() / 3];
    let tmp = tempfile::tempdir().unwrap();
    let cut = |c: usize| read_cut(tmp.path(), "intel.bag", &bytes, c, &full, &opts);

    let mut counts = Vec::new();
    for c in [at(0.5), at(0.99), bytes.len() - 1] {
        counts.push((c, cut(c).scans.len()));
    }
    // Inside a chunk header (in its first and in its last field): that chunk is dropped, as
    // if the file ended where it starts.
    let before_a = cut(a.pos).scans.len();
    assert_eq!(cut(a.pos + 10).scans.len(), before_a);
    let log = cut(a.data - 6);
    assert_eq!(log.scans.len(), before_a);
    let note = cut_note(&log).unwrap();
    assert!(note.contains("inside the header of chunk"), "{note}");
    // Inside a bz2 chunk's data: it does not decompress, so it is dropped; the chunk whole
    // (the file cut at its index records) adds its scans.
    let before_b = cut(b.pos).scans.len();
    let log = cut(b.data + (b.end - b.data) / 2);
    assert_eq!(log.scans.len(), before_b);
    let note = cut_note(&log).unwrap();
    assert!(
        note.contains("(bz2), dropped since it does not decompress"),
        "{note}"
    );
    let after_b = cut(b.end + 10).scans.len();
    assert!(after_b > before_b, "{after_b} vs {before_b}");
    counts.extend([(a.pos, before_a), (b.pos, before_b), (b.end + 10, after_b)]);
    counts.sort();
    assert!(
        counts.windows(2).all(|w| w[0].1 < w[1].1),
        "scans read do not grow with the cut: {counts:?}"
    );
    // Cut inside the index section (its last record): every scan is there.
    let last = *records(&bytes, 13).last().unwrap();
    let log = cut(last.data + 3);
    assert_eq!(log.scans.len(), full.scans.len());
    assert!(cut_note(&log).unwrap().contains("every chunk is intact"));
}

#[test]
fn cut_uncompressed_bag_keeps_the_whole_messages_of_the_cut_chunk() {
    let src = require_dataset("bags/ccny_laser_scan_matcher_demo.bag");
    let bytes = std::fs::read(&src).unwrap();
    let opts = ReadOptions::as_recorded();
    let full = read(&src, &opts);
    assert!(cut_note(&full).is_none(), "{:?}", full.notes);
    let chunks = chunks(&bytes);
    let c = chunks[0];
    // The chunk's data is its records, uncompressed: cut inside its fourth message's data.
    let inner: Vec<Rec> = records(&bytes[..c.end], c.data);
    let msgs: Vec<&Rec> = inner.iter().filter(|r| r.op == OP_MSG).collect();
    assert!(msgs.len() > 4, "{} messages in the chunk", msgs.len());
    let tmp = tempfile::tempdir().unwrap();
    let cut = |c: usize| read_cut(tmp.path(), "ccny.bag", &bytes, c, &full, &opts);
    let log = cut(msgs[3].data + 100);
    // The bag's only topic is /scan: its three whole messages are three scans.
    assert_eq!(log.scans.len(), 3);
    let note = cut_note(&log).unwrap();
    assert!(
        note.contains("(uncompressed), of which 3 whole messages were kept"),
        "{note}"
    );
    // The index record after the chunk declares 20 bytes an entry (an old writer's bug) but
    // holds 12: cut between its real and its declared end, it is repaired by its count and
    // the chunk after it (cut) is read as far as it is whole.
    let index = records(&bytes, 13)
        .into_iter()
        .find(|r| r.op == OP_INDEX && r.pos == c.end)
        .unwrap();
    let declared = index.data + u32_at(&bytes, index.data - 4);
    assert!(declared > index.end + 1000, "{declared} vs {}", index.end);
    let whole_first = cut(index.end).scans.len();
    assert!(whole_first > log.scans.len());
    let log = cut(index.end + 1000);
    assert_eq!(log.scans.len(), whole_first);
    assert!(
        cut_note(&log)
            .unwrap()
            .contains("inside chunk 2 (uncompressed)")
    );
}

#[test]
fn bag_cut_before_its_first_message_is_an_error() {
    let bytes = std::fs::read(require_dataset("bags/benchmark/intel.orig.bag")).unwrap();
    let first = chunks(&bytes)[0];
    let tmp = tempfile::tempdir().unwrap();
    for cut in [13, 100, first.pos, first.data + 1000] {
        let p = tmp.path().join("early.bag");
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let s = read_log(&p, &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            !s.contains('\n') && s.contains("early.bag") && s.contains("before its first message"),
            "cut at {cut}: {s}"
        );
    }
}

/// Where the ACES MCAP's summary section starts (from its footer).
fn summary_start(bytes: &[u8]) -> usize {
    mcap::read::footer(bytes).unwrap().summary_start as usize
}

#[test]
fn cut_mcap_reads_the_messages_before_the_cut() {
    let src = require_dataset("bags/derived/aces_ros2/aces_ros2.mcap");
    let bytes = std::fs::read(&src).unwrap();
    let opts = ReadOptions::as_recorded();
    let full = read(&src, &opts);
    assert_eq!(full.scans.len(), 7374);
    assert!(cut_note(&full).is_none(), "{:?}", full.notes);
    let tmp = tempfile::tempdir().unwrap();
    let s = summary_start(&bytes);
    let mut counts = Vec::new();
    for f in [0.25, 0.5, 0.75] {
        let c = (s as f64 * f) as usize;
        let log = read_cut(tmp.path(), "aces.mcap", &bytes, c, &full, &opts);
        assert!(cut_note(&log).unwrap().contains("inside its data section"));
        counts.push(log.scans.len());
    }
    assert!(counts.windows(2).all(|w| w[0] < w[1]), "{counts:?}");
    assert!(*counts.last().unwrap() < full.scans.len());
    // Cut right before the summary section, or inside it: every message is there.
    for c in [s, s + 30, bytes.len() - 1] {
        let log = read_cut(tmp.path(), "aces.mcap", &bytes, c, &full, &opts);
        assert_eq!(log.scans, full.scans, "cut at {c}");
        assert_eq!(log.odometry, full.odometry, "cut at {c}");
        assert!(cut_note(&log).unwrap().contains("every message is intact"));
    }
    // In a rosbag2 directory the note names the storage file.
    let dir = tmp.path().join("aces_ros2");
    std::fs::create_dir(&dir).unwrap();
    std::fs::copy(
        src.with_file_name("metadata.yaml"),
        dir.join("metadata.yaml"),
    )
    .unwrap();
    std::fs::write(dir.join("aces_ros2_0.mcap"), &bytes[..bytes.len() / 2]).unwrap();
    let log = read(&dir, &opts);
    assert!(
        cut_note(&log)
            .unwrap()
            .contains("aces_ros2_0.mcap is cut off"),
        "{:?}",
        log.notes
    );
    // A crashed recording's last split file may hold no message yet: the others are read.
    std::fs::write(dir.join("aces_ros2_0.mcap"), &bytes).unwrap();
    std::fs::write(dir.join("aces_ros2_1.mcap"), &bytes[..40]).unwrap();
    let log = read(&dir, &opts);
    assert_eq!(log.scans, full.scans);
    let note = cut_note(&log).unwrap();
    assert!(
        note.contains("aces_ros2_1.mcap is cut off at byte 40"),
        "{note}"
    );
    // Cut before the first message: an error.
    let p: PathBuf = tmp.path().join("early.mcap");
    std::fs::write(&p, &bytes[..40]).unwrap();
    let s = read_log(&p, &opts).unwrap_err().to_string();
    assert!(
        s.contains("early.mcap") && s.contains("before its first message"),
        "{s}"
    );
}

/// Overwrites the value of header field `name` of the record at `pos` with `value`.
fn patch_field(b: &mut [u8], pos: usize, name: &[u8], value: &[u8]) {
    let hlen = u32_at(b, pos);
    let mut h = pos + 4;
    while h < pos + 4 + hlen {
        let flen = u32_at(b, h);
        if b[h + 4..h + 4 + flen].starts_with(name) {
            let at = h + 4 + name.len();
            b[at..at + value.len()].copy_from_slice(value);
            return;
        }
        h += 4 + flen;
    }
    panic!("no field {}", String::from_utf8_lossy(name));
}

/// `bytes[..cut]` as a recording stopped by a crash inside `chunk` leaves it: rosbag writes
/// the bag header with index_pos 0 and each chunk header with sizes 0, and fills them in only
/// when it closes the chunk and the bag.
fn crashed(bytes: &[u8], chunk: Rec, cut: usize) -> Vec<u8> {
    let mut b = bytes[..cut].to_vec();
    patch_field(&mut b, 13, b"index_pos=", &[0; 8]);
    patch_field(&mut b, chunk.pos, b"size=", &[0; 4]);
    b[chunk.data - 4..chunk.data].copy_from_slice(&[0; 4]);
    b
}

#[test]
fn crashed_recordings_are_read_up_to_their_unfinished_chunk() {
    let tmp = tempfile::tempdir().unwrap();
    // Uncompressed: the unfinished chunk's whole messages are kept, as in a cut copy.
    let src = require_dataset("bags/ccny_laser_scan_matcher_demo.bag");
    let bytes = std::fs::read(&src).unwrap();
    let opts = ReadOptions::as_recorded();
    let full = read(&src, &opts);
    let c = chunks(&bytes)[1];
    let msgs: Vec<Rec> = records(&bytes[..c.end], c.data)
        .into_iter()
        .filter(|r| r.op == OP_MSG)
        .collect();
    let at = msgs[5].data + 100;
    let copy = read_cut(tmp.path(), "copy.bag", &bytes, at, &full, &opts);
    let b = crashed(&bytes, c, at);
    let log = read_cut(tmp.path(), "crashed.bag", &b, b.len(), &full, &opts);
    assert_eq!(log.scans.len(), copy.scans.len());
    let note = cut_note(&log).unwrap();
    assert!(
        note.contains(
            "(uncompressed, left unfinished by the recorder), of which 5 whole messages were kept"
        ),
        "{note}"
    );
    assert!(log.notes.iter().any(|n| n.contains("bag has no index")));
    // bz2: what the recorder had not flushed does not decompress; the chunks before it read.
    let src = require_dataset("bags/benchmark/intel.orig.bag");
    let bytes = std::fs::read(&src).unwrap();
    let opts = recording_order();
    let full = read(&src, &opts);
    let c = chunks(&bytes)[10];
    let before = read_cut(tmp.path(), "copy.bag", &bytes, c.pos, &full, &opts);
    let b = crashed(&bytes, c, c.data + (c.end - c.data) / 2);
    let log = read_cut(tmp.path(), "crashed.bag", &b, b.len(), &full, &opts);
    assert_eq!(log.scans.len(), before.scans.len());
    let note = cut_note(&log).unwrap();
    assert!(
        note.contains("chunk 11 (bz2, left unfinished by the recorder), dropped"),
        "{note}"
    );
}
