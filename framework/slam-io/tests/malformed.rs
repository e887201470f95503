//! Malformed input gives a one-line error naming the file (and the line for text formats),
//! never a panic.

use slam_core::datasets::require_dataset;
use slam_io::{IoError, ReadOptions, read_log};
use std::path::{Path, PathBuf};

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Reads and expects an error; checks it is one line, names the file, and (if given) the line.
fn expect_err(p: &Path, line: Option<usize>) -> String {
    let e: IoError = match read_log(p, &ReadOptions::default()) {
        Ok(log) => panic!(
            "{} read without error: {} scans",
            p.display(),
            log.scans.len()
        ),
        Err(e) => e,
    };
    let s = e.to_string();
    assert!(!s.contains('\n'), "multi-line error: {s}");
    let name = p.file_name().unwrap().to_str().unwrap();
    assert!(s.contains(name), "error does not name the file: {s}");
    assert_eq!(e.line_number(), line, "{s}");
    if let Some(l) = line {
        assert!(s.contains(&format!("{name}:{l}: ")), "{s}");
    }
    s
}

/// Deterministic pseudo-random offsets (no rand dependency for a test).
fn offsets(len: usize, n: usize, seed: u64) -> Vec<usize> {
    let mut x = seed;
    (0..n)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 33) as usize % len
        })
        .collect()
}

/// A cut-off file is either read up to the cut, with a note saying so, or (cut before its
/// first message) refused with a one-line error naming it; never a panic. Returns whether it
/// was read.
fn read_or_refuse_cut(p: &Path, cut: usize) -> bool {
    match read_log(p, &ReadOptions::default()) {
        Ok(log) => {
            assert!(
                log.notes.iter().any(|n| n.contains("is cut off at byte")),
                "cut at {cut}: read without a note: {:?}",
                log.notes
            );
            true
        }
        Err(e) => {
            let s = e.to_string();
            let name = p.file_name().unwrap().to_str().unwrap();
            assert!(!s.contains('\n') && s.contains(name), "cut at {cut}: {s}");
            false
        }
    }
}

#[test]
fn cut_bags_are_read_or_refused() {
    let dir = tempfile::tempdir().unwrap();
    for rel in [
        "bags/ccny_laser_scan_matcher_demo.bag",
        "bags/benchmark/aces.orig.bag",
    ] {
        let bytes = std::fs::read(require_dataset(rel)).unwrap();
        let mut cuts = vec![5, 13, 100, 4200, bytes.len() / 2, bytes.len() - 1];
        cuts.extend(offsets(
            bytes.len(),
            if rel.contains("ccny") { 12 } else { 3 },
            7,
        ));
        for cut in cuts {
            let p = write(dir.path(), "cut.bag", &bytes[..cut]);
            let read = read_or_refuse_cut(&p, cut);
            // Half the file and more holds many whole messages.
            assert!(read || cut < bytes.len() / 2, "cut at {cut} refused");
        }
        // Cut before the bag header ends: nothing to read.
        for cut in [5, 13, 100] {
            let p = write(dir.path(), "cut.bag", &bytes[..cut]);
            expect_err(&p, None);
        }
    }
}

#[test]
fn corrupted_bag_bytes_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(require_dataset("bags/ccny_laser_scan_matcher_demo.bag")).unwrap();
    for (k, at) in offsets(bytes.len(), 40, 11).into_iter().enumerate() {
        let mut b = bytes.clone();
        for (j, byte) in b.iter_mut().skip(at).take(4).enumerate() {
            *byte ^= 0x5a ^ (k + j) as u8;
        }
        let p = write(dir.path(), "corrupt.bag", &b);
        // Flipped range bytes are still a valid bag; anything else must be a clean error.
        if let Err(e) = read_log(&p, &ReadOptions::default()) {
            let s = e.to_string();
            assert!(!s.contains('\n') && s.contains("corrupt.bag"), "{s}");
        }
    }
    // Damaged bz2 data in the first chunk of a compressed bag.
    let mut b = std::fs::read(require_dataset("bags/benchmark/aces.orig.bag")).unwrap();
    for byte in &mut b[6000..6100] {
        *byte = !*byte;
    }
    let s = expect_err(&write(dir.path(), "bz2.bag", &b), None);
    assert!(s.contains("chunk"), "{s}");
}

#[test]
fn cut_mcap_is_read_or_refused() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(require_dataset("bags/derived/aces_ros2/aces_ros2.mcap")).unwrap();
    for cut in [3, 8, 200] {
        expect_err(&write(dir.path(), "cut.mcap", &bytes[..cut]), None);
    }
    let mut cuts = vec![bytes.len() / 3, bytes.len() - 10];
    cuts.extend(offsets(bytes.len(), 4, 5));
    for cut in cuts {
        let read = read_or_refuse_cut(&write(dir.path(), "cut.mcap", &bytes[..cut]), cut);
        assert!(read || cut < bytes.len() / 3, "cut at {cut} refused");
    }
}

#[test]
fn carmen_line_errors_name_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let odom = "ODOM 0 0 0 0 0 0 1.0 host 1.0\n";
    let cases: [(&str, String, &str); 8] = [
        (
            "huge.log",
            format!("{odom}FLASER 3 1.0 2.0 1e39 0 0 0 0 0 0 2.0 host 2.0\n"),
            "reading 3 is '1e39': beyond any range a laser can report",
        ),
        (
            "few.log",
            format!("{odom}FLASER 3 1.0 2.0 0 0 0 0 0 0 2.0 host 2.0\n"),
            "FLASER declares 3 readings but has 2",
        ),
        (
            "raw.log",
            format!("# c\n{odom}RAWLASER1 0 -1.5 3.14 0.01 50 0.01 0 3 1.0 2.0 0 2.0 host 2.0\n"),
            "RAWLASER1 declares 3 readings",
        ),
        (
            "nan.log",
            format!("{odom}FLASER 3 1.0 nan 3.0 0 0 0 0 0 0 2.0 host 2.0\n"),
            "reading 2 is 'nan'",
        ),
        (
            "inf.log",
            format!("{odom}FLASER 3 1.0 2.0 inf 0 0 0 0 0 0 2.0 host 2.0\n"),
            "non-finite",
        ),
        (
            "word.log",
            format!("{odom}FLASER 3 1.0 2.0 3.0 0 zero 0 0 0 0 2.0 host 2.0\n"),
            "'zero' is not a number",
        ),
        (
            "odom.log",
            "ODOM 0 0 0 0 0 1.0 host 1.0\n".to_string(),
            "should have 9 fields, but it has 8",
        ),
        (
            "count.log",
            format!("{odom}FLASER three 1 2 3\n"),
            "num_readings 'three' is not a count",
        ),
    ];
    for (name, text, expected) in cases {
        let p = write(dir.path(), name, text.as_bytes());
        let line = if name == "odom.log" {
            1
        } else if name == "raw.log" {
            3
        } else {
            2
        };
        let s = expect_err(&p, Some(line));
        assert!(s.contains(expected), "{name}: {s}");
    }
}

#[test]
fn empty_unknown_and_broken_containers() {
    let dir = tempfile::tempdir().unwrap();
    assert!(expect_err(&write(dir.path(), "empty.log", b""), None).contains("empty file"));
    assert!(expect_err(&write(dir.path(), "empty.bag", b""), None).contains("empty file"));
    let s = expect_err(
        &write(dir.path(), "junk.bin", &[0u8, 1, 2, 3, 255, 254]),
        None,
    );
    assert!(s.contains("unrecognised log format"), "{s}");
    let s = expect_err(&write(dir.path(), "old.bag", b"#ROSBAG V1.2\nxxxx"), None);
    assert!(s.contains("unsupported ROS bag version"), "{s}");
    // gzip magic but truncated stream.
    let s = expect_err(
        &write(dir.path(), "cut.log.gz", &[0x1f, 0x8b, 8, 0, 0, 0]),
        None,
    );
    assert!(s.contains("gzip"), "{s}");
    // A text log with no laser lines.
    let s = expect_err(
        &write(dir.path(), "nolaser.log", b"ODOM 0 0 0 0 0 0 1.0 h 1.0\n"),
        None,
    );
    assert!(s.contains("no laser messages"), "{s}");
    // A directory that is not a rosbag2 bag, one without storage files, and one whose sqlite3
    // storage file is not a database (the error names that file).
    let sub = dir.path().join("notabag");
    std::fs::create_dir(&sub).unwrap();
    assert!(expect_err(&sub, None).contains("not a rosbag2"));
    std::fs::write(sub.join("metadata.yaml"), "x: 1\n").unwrap();
    assert!(expect_err(&sub, None).contains("no storage file"));
    std::fs::write(sub.join("notabag_0.db3"), "x").unwrap();
    let s = read_log(&sub, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        !s.contains('\n') && s.contains("notabag_0.db3") && s.contains("rosbag2 sqlite3"),
        "{s}"
    );
    // Missing file: the OS error, still naming the file.
    let s = expect_err(&dir.path().join("missing.bag"), None);
    assert!(s.contains("missing.bag"), "{s}");
}

#[test]
fn truncated_carmen_gzip_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(require_dataset("carmen/corrected/orebro-corrected.log.gz")).unwrap();
    let s = expect_err(
        &write(dir.path(), "orebro.log.gz", &bytes[..bytes.len() / 2]),
        None,
    );
    assert!(s.contains("gzip"), "{s}");
}

#[test]
fn format_detection() {
    use slam_io::{LogFormat, detect_format};
    let cases = [
        ("bags/benchmark/aces.orig.bag", LogFormat::Ros1Bag),
        ("bags/derived/aces_ros2", LogFormat::Rosbag2Dir),
        ("bags/derived/aces_ros2/aces_ros2.mcap", LogFormat::Mcap),
        ("derived/aces.from-bag.log.gz", LogFormat::CarmenGz),
    ];
    for (rel, f) in cases {
        assert_eq!(detect_format(&require_dataset(rel)).unwrap(), f, "{rel}");
    }
    let dir = tempfile::tempdir().unwrap();
    // Extension-less CARMEN text is recognised by its first message.
    let p = write(
        dir.path(),
        "noext",
        b"# c\nPARAM a b\nODOM 0 0 0 0 0 0 1 h 1\n",
    );
    assert_eq!(detect_format(&p).unwrap(), LogFormat::Carmen);
    let p = write(dir.path(), "prose.txt", b"hello world\n");
    assert!(
        detect_format(&p)
            .unwrap_err()
            .to_string()
            .contains("unrecognised")
    );
}

/// A record inside a compressed MCAP chunk whose length field is corrupt (1 TiB): a clean
/// error, before anything is allocated for it. The streaming reader sets no limit of its own
/// and would allocate what the field says.
#[test]
fn corrupt_record_length_in_a_compressed_mcap_chunk_is_an_error() {
    use std::io::Write;
    fn record(op: u8, body: &[u8]) -> Vec<u8> {
        let mut v = vec![op];
        v.extend((body.len() as u64).to_le_bytes());
        v.extend(body);
        v
    }
    fn string(s: &str) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend(s.as_bytes());
        v
    }
    // The chunk's records: a message record that declares 1 TiB and holds 16 bytes.
    let mut inner = vec![0x05];
    inner.extend((1u64 << 40).to_le_bytes());
    inner.extend([0u8; 16]);
    let mut enc = lz4::EncoderBuilder::new().build(Vec::new()).unwrap();
    enc.write_all(&inner).unwrap();
    let (compressed, res) = enc.finish();
    res.unwrap();
    let mut chunk = Vec::new();
    chunk.extend(0u64.to_le_bytes()); // message start time
    chunk.extend(0u64.to_le_bytes()); // message end time
    chunk.extend((inner.len() as u64).to_le_bytes()); // uncompressed size
    chunk.extend(0u32.to_le_bytes()); // uncompressed CRC (0: none)
    chunk.extend(string("lz4"));
    chunk.extend((compressed.len() as u64).to_le_bytes());
    chunk.extend(&compressed);
    let magic = b"\x89MCAP0\r\n";
    let mut file = magic.to_vec();
    file.extend(record(0x01, &[string("ros2"), string("test")].concat()));
    file.extend(record(0x06, &chunk));
    file.extend(record(0x0f, &0u32.to_le_bytes())); // data end
    file.extend(record(0x02, &[0u8; 20])); // footer, no summary
    file.extend(magic);
    let dir = tempfile::tempdir().unwrap();
    let s = expect_err(&write(dir.path(), "huge.mcap", &file), None);
    assert!(
        s.contains("corrupt MCAP") && s.contains("exceeds limit"),
        "{s}"
    );
}
