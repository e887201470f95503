//! rosbag2 sqlite3 storage (`.db3`): the same messages read from MCAP and from sqlite3 give
//! the same log, and bad sqlite3 input gives a one-line error naming the file.

use rusqlite::Connection;
use slam_core::datasets::require_dataset;
use slam_io::{IoError, LogFormat, ReadOptions, detect_format, read_log};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The rosbag2 sqlite3 schema (the columns every ROS 2 release has; later ones add more).
const SCHEMA: &str = "
    CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
        serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
    CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
        timestamp INTEGER NOT NULL, data BLOB NOT NULL);
    CREATE INDEX timestamp_idx ON messages (timestamp ASC);";

/// A stored message: topic, type, serialization format, log time (ns), data.
type Stored = (String, String, String, u64, Vec<u8>);

/// Writes `messages` into a new rosbag2 sqlite3 file.
fn write_db3(path: &Path, messages: &[Stored]) {
    let mut db = Connection::open(path).unwrap();
    db.execute_batch(SCHEMA).unwrap();
    let tx = db.transaction().unwrap();
    let mut ids: HashMap<String, i64> = HashMap::new();
    for (topic, type_name, format, stamp, data) in messages {
        let next = ids.len() as i64 + 1;
        let id = *ids.entry(topic.clone()).or_insert_with(|| {
            tx.execute(
                "INSERT INTO topics VALUES (?1, ?2, ?3, ?4, '')",
                (next, topic, type_name, format),
            )
            .unwrap();
            next
        });
        tx.execute(
            "INSERT INTO messages (topic_id, timestamp, data) VALUES (?1, ?2, ?3)",
            (id, *stamp as i64, data),
        )
        .unwrap();
    }
    tx.commit().unwrap();
}

/// Every message of an MCAP file, in file order, with its channel's topic, schema and encoding.
fn mcap_messages(bytes: &[u8]) -> Vec<Stored> {
    mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            let ch = &m.channel;
            let schema = ch
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            (
                ch.topic.clone(),
                schema,
                ch.message_encoding.clone(),
                m.log_time,
                m.data.into_owned(),
            )
        })
        .collect()
}

const METADATA: &str =
    "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: sqlite3\n";

#[test]
fn aces_db3_equals_mcap() {
    let mcap = require_dataset("bags/derived/aces_ros2/aces_ros2.mcap");
    let messages = mcap_messages(&std::fs::read(&mcap).unwrap());
    let tmp = tempfile::tempdir().unwrap();
    // A bare file with everything, and a directory split in three as rosbag2 splits.
    let bare = tmp.path().join("aces.db3");
    write_db3(&bare, &messages);
    let dir = tmp.path().join("aces_sqlite");
    std::fs::create_dir(&dir).unwrap();
    std::fs::write(dir.join("metadata.yaml"), METADATA).unwrap();
    let third = messages.len().div_ceil(3);
    for (k, part) in messages.chunks(third).enumerate() {
        write_db3(&dir.join(format!("aces_sqlite_{k}.db3")), part);
    }
    assert_eq!(detect_format(&bare).unwrap(), LogFormat::Rosbag2Db3);
    assert_eq!(detect_format(&dir).unwrap(), LogFormat::Rosbag2Dir);

    for opts in [ReadOptions::as_recorded(), ReadOptions::default()] {
        let want = read_log(&mcap, &opts).unwrap();
        assert_eq!(want.scans.len(), 7374);
        for p in [&bare, &dir] {
            let got = read_log(p, &opts).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(got.scans, want.scans, "{}", p.display());
            assert_eq!(got.odometry, want.odometry, "{}", p.display());
            assert_eq!(got.laser_offset, want.laser_offset);
            assert_eq!(got.notes, want.notes);
            assert!(got.source.contains("sqlite3"), "{}", got.source);
        }
    }
}

/// A CDR `sensor_msgs/msg/LaserScan` (little-endian, alignment from the payload start).
fn cdr_scan(sec: i32, ranges: &[f32]) -> Vec<u8> {
    let mut b = vec![0u8, 1, 0, 0];
    b.extend(sec.to_le_bytes());
    b.extend(0u32.to_le_bytes());
    b.extend(6u32.to_le_bytes());
    b.extend(b"laser\0");
    while (b.len() - 4) % 4 != 0 {
        b.push(0);
    }
    // angle_min, angle_max, angle_increment, time_increment, scan_time, range_min, range_max
    for v in [-1.0f32, 1.0, 1.0, 0.0, 0.1, 0.1, 30.0] {
        b.extend(v.to_le_bytes());
    }
    b.extend((ranges.len() as u32).to_le_bytes());
    for r in ranges {
        b.extend(r.to_le_bytes());
    }
    b.extend(0u32.to_le_bytes());
    b
}

fn stored(topic: &str, type_name: &str, format: &str, t: u64, data: Vec<u8>) -> Stored {
    (topic.into(), type_name.into(), format.into(), t, data)
}

fn one_line_err(p: &Path) -> String {
    let e: IoError = read_log(p, &ReadOptions::as_recorded()).unwrap_err();
    let s = e.to_string();
    assert!(!s.contains('\n'), "{s}");
    let name = p.file_name().unwrap().to_str().unwrap();
    assert!(s.contains(name), "the error does not name {name}: {s}");
    s
}

#[test]
fn synthetic_db3_files() {
    let tmp = tempfile::tempdir().unwrap();
    let path = |n: &str| -> PathBuf { tmp.path().join(n) };
    let scan = "sensor_msgs/msg/LaserScan";

    // CDR scans are read; the same type stored as JSON is listed but never decoded.
    let p = path("mixed.db3");
    write_db3(
        &p,
        &[
            stored("/scan", scan, "cdr", 2, cdr_scan(11, &[1.5, 2.5, 3.5])),
            stored("/scan_json", scan, "json", 1, b"{}".to_vec()),
            stored("/scan", scan, "cdr", 1, cdr_scan(10, &[1.0, 2.0, 3.0])),
        ],
    );
    let log = read_log(&p, &ReadOptions::as_recorded()).unwrap();
    let stamps: Vec<f64> = log.scans.iter().map(|s| s.stamp).collect();
    assert_eq!(stamps, vec![10.0, 11.0]);
    assert_eq!(log.scans[1].ranges, vec![1.5, 2.5, 3.5]);
    assert_eq!(log.scans[0].angle_min, -1.0);

    // Only a non-cdr scan topic: refused, listing it with its format.
    let p = path("json.db3");
    write_db3(&p, &[stored("/scan", scan, "json", 1, b"{}".to_vec())]);
    let s = one_line_err(&p);
    assert!(
        s.contains("no sensor_msgs/LaserScan topic")
            && s.contains("/scan [sensor_msgs/msg/LaserScan (json)] (1)"),
        "{s}"
    );

    // The tables but no messages.
    let p = path("empty.db3");
    write_db3(&p, &[]);
    let s = one_line_err(&p);
    assert!(s.contains("has no messages"), "{s}");

    // An SQLite database that is not a rosbag2 bag.
    let p = path("other.db3");
    Connection::open(&p)
        .unwrap()
        .execute_batch("CREATE TABLE t(x)")
        .unwrap();
    let s = one_line_err(&p);
    assert!(s.contains("rosbag2 sqlite3") && s.contains("topics"), "{s}");

    // A corrupt file: the SQLite header, then garbage; and garbage with the extension.
    let mut bytes = b"SQLite format 3\0".to_vec();
    bytes.extend((0..4000u32).map(|i| (i * 7919 % 251) as u8));
    let p = path("corrupt.db3");
    std::fs::write(&p, &bytes).unwrap();
    let s = one_line_err(&p);
    assert!(s.contains("rosbag2 sqlite3"), "{s}");
    let p = path("junk.db3");
    std::fs::write(&p, b"not a database at all").unwrap();
    let s = one_line_err(&p);
    assert!(s.contains("rosbag2 sqlite3"), "{s}");

    // In a directory, the error names the storage file.
    let dir = path("bag");
    std::fs::create_dir(&dir).unwrap();
    std::fs::write(dir.join("metadata.yaml"), METADATA).unwrap();
    std::fs::write(dir.join("bag_0.db3"), b"x").unwrap();
    let s = read_log(&dir, &ReadOptions::as_recorded())
        .unwrap_err()
        .to_string();
    assert!(!s.contains('\n') && s.contains("bag_0.db3"), "{s}");
}
