//! `slam convert` walks its source with the readers' own container dispatch: whatever `slam
//! run` refuses it refuses with the same line, and a cut-off source gives the reader's note.

use slam_core::datasets::require_dataset;
use slam_io::{Compression, ReadOptions, convert, read_log, read_raw};
use std::path::Path;

/// The reader's error on `input` and the converter's, which must be the same one line.
fn both_refuse(input: &Path, out: &Path) -> String {
    let read = read_log(input, &ReadOptions::default())
        .expect_err("the reader refuses it")
        .to_string();
    let conv = convert(input, out, Compression::Zstd)
        .expect_err("the converter refuses it")
        .to_string();
    assert_eq!(conv, read);
    assert!(!read.contains('\n'), "{read}");
    assert!(!out.exists(), "nothing is written");
    read
}

/// The note a cut-off container gets.
fn cut_notes(notes: &[String]) -> Vec<&String> {
    notes
        .iter()
        .filter(|n| n.contains("is cut off at byte"))
        .collect()
}

/// A rosbag2 directory with ACES' metadata.yaml and the given storage files.
fn rosbag2_dir(dir: &Path, files: &[(&str, &[u8])]) {
    let src = require_dataset("bags/derived/aces_ros2/metadata.yaml");
    std::fs::create_dir(dir).unwrap();
    std::fs::copy(&src, dir.join("metadata.yaml")).unwrap();
    for (name, bytes) in files {
        std::fs::write(dir.join(name), bytes).unwrap();
    }
}

#[test]
fn a_rosbag2_directory_the_reader_refuses_is_refused_with_its_line() {
    let mcap = std::fs::read(require_dataset("bags/derived/aces_ros2/aces_ros2.mcap")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    // Both storages: which one is meant is not guessed.
    let both = tmp.path().join("both");
    rosbag2_dir(&both, &[("aces_0.mcap", &mcap), ("aces_0.db3", b"x")]);
    let e = both_refuse(&both, &out);
    assert!(
        e.contains("both .mcap and .db3") && e.contains("give one of the files"),
        "{e}"
    );
    // No storage file at all.
    let none = tmp.path().join("none");
    rosbag2_dir(&none, &[]);
    let e = both_refuse(&none, &out);
    assert!(e.contains("no storage file"), "{e}");
}

#[test]
fn a_cut_mcap_converts_as_the_reader_reads_it() {
    let src = require_dataset("bags/derived/aces_ros2/aces_ros2.mcap");
    let bytes = std::fs::read(&src).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.mcap");
    // Cut before its first message: refused, as a file and as a directory's only split file.
    let early = tmp.path().join("early.mcap");
    std::fs::write(&early, &bytes[..40]).unwrap();
    let e = both_refuse(&early, &out);
    assert!(
        e.contains("early.mcap") && e.contains("before its first message"),
        "{e}"
    );
    let dir = tmp.path().join("early");
    rosbag2_dir(&dir, &[("aces_ros2_0.mcap", &bytes[..40])]);
    let e = both_refuse(&dir, &out);
    assert!(e.contains("before its first message"), "{e}");

    // Cut halfway: converted up to the cut, with the reader's note, and the conversion holds
    // the scans the reader reads from the cut file.
    let half = tmp.path().join("half.mcap");
    std::fs::write(&half, &bytes[..bytes.len() / 2]).unwrap();
    let c = convert(&half, &out, Compression::Zstd).unwrap();
    let opts = ReadOptions::as_recorded();
    let read = read_raw(&half, &opts).unwrap();
    let note = cut_notes(&read.notes);
    assert_eq!(cut_notes(&c.notes), note);
    assert!(note[0].contains("inside its data section"), "{note:?}");
    let (a, b) = (
        read_log(&half, &opts).unwrap(),
        read_log(&out, &opts).unwrap(),
    );
    assert!(
        a.scans.len() > 1000 && a.scans.len() < 7374,
        "{}",
        a.scans.len()
    );
    assert_eq!(a.scans, b.scans);
    assert_eq!(a.odometry, b.odometry);
    assert!(cut_notes(&b.notes).is_empty(), "{:?}", b.notes);

    // A crashed recording's last split file holds no message yet: the others are converted,
    // with the reader's note naming that file.
    let split = tmp.path().join("split");
    rosbag2_dir(
        &split,
        &[
            ("aces_ros2_0.mcap", &bytes),
            ("aces_ros2_1.mcap", &bytes[..40]),
        ],
    );
    let c = convert(&split, &out, Compression::Lz4).unwrap();
    let read = read_raw(&split, &opts).unwrap();
    let note = cut_notes(&read.notes);
    assert_eq!(cut_notes(&c.notes), note);
    assert!(
        note[0].contains("aces_ros2_1.mcap is cut off at byte 40"),
        "{note:?}"
    );
    assert_eq!(c.format, "rosbag2 (MCAP)");
    assert_eq!(read_log(&out, &opts).unwrap().scans.len(), 7374);
}
