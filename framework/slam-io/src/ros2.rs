//! ROS 2 bags: an MCAP file, a rosbag2 sqlite3 file (`.db3`, the default storage before ROS 2
//! Iron), or a rosbag2 directory (`metadata.yaml` + `*.mcap` or `*.db3` storage files).
//!
//! Both storages hold the same CDR messages. Every message of either goes through
//! [`add_message`] into the shared [`Collector`], so topic detection, decoding and notes cannot
//! diverge between them. Only `cdr` messages are decoded; others are listed in topic errors but
//! ignored.
//!
//! MCAP is walked record by record with the `mcap` crate's streaming reader, which needs neither
//! the summary section nor the footer: a file cut off by a crash is read up to its last intact
//! message, with a note ([`Cut`]).

use crate::IoError;
use crate::ros::{Collector, Cut, Times, Walked};
use crate::rosmsg::Wire;
use mcap::McapError;
use mcap::read::ChannelAccumulator;
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub(crate) const MAGIC: &[u8] = b"\x89MCAP0\r\n";
/// The first 16 bytes of every SQLite 3 database file.
pub(crate) const SQLITE_MAGIC: &[u8] = b"SQLite format 3\0";

/// The storage files of a rosbag2 directory with extension `ext`, split bags in the order of
/// their number (`_0`, `_1`, … `_10`: a plain name sort would put `_10` before `_2`).
pub(crate) fn storage_files(dir: &Path, ext: &str) -> Result<Vec<PathBuf>, IoError> {
    let rd = std::fs::read_dir(dir).map_err(|e| IoError::io(dir, &e))?;
    let mut v = Vec::new();
    for e in rd {
        let e = e.map_err(|e| IoError::io(dir, &e))?;
        let p = e.path();
        if p.extension().is_some_and(|x| x == ext) && p.is_file() {
            v.push(p);
        }
    }
    v.sort_by_key(|p| split_key(p));
    Ok(v)
}

/// `bag_12.db3` → (`bag`, 12); a name without a numeric `_N` suffix sorts by name alone.
fn split_key(p: &Path) -> (String, Option<u64>, String) {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    match stem.rsplit_once('_') {
        Some((base, n)) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => {
            (base.to_string(), n.parse().ok(), stem.clone())
        }
        _ => (stem.clone(), None, stem),
    }
}

/// Walks a rosbag2 directory's storage files (all `.mcap` or all `.db3`, split files in the
/// order of their number) into `col`.
pub(crate) fn walk_dir(dir: &Path, mut col: Collector) -> Result<Walked, IoError> {
    let mcap = storage_files(dir, "mcap")?;
    let db3 = storage_files(dir, "db3")?;
    if !mcap.is_empty() && !db3.is_empty() {
        return Err(IoError::format(
            dir,
            "rosbag2 directory holds both .mcap and .db3 storage files; give one of the files",
        ));
    }
    let mut notes = Vec::new();
    let mut cuts = Vec::new();
    let format = if !mcap.is_empty() {
        for f in &mcap {
            let bytes = std::fs::read(f).map_err(|e| IoError::io(f, &e))?;
            if let Some(cut) = collect_mcap(f, &bytes, &mut col)? {
                cuts.push(cut);
            }
        }
        // The last split file of a crashed recording may hold no message yet.
        if let Some(c) = cuts.first()
            && col.messages() == 0
        {
            return Err(before_first(c));
        }
        "rosbag2 (MCAP)"
    } else if !db3.is_empty() {
        for f in &db3 {
            collect_db3(f, &mut col, &mut notes)?;
        }
        "rosbag2 (sqlite3)"
    } else {
        return Err(IoError::format(
            dir,
            "rosbag2 directory has no storage file (expected *.mcap or *.db3)",
        ));
    };
    Ok(Walked {
        col,
        notes,
        cuts,
        format,
    })
}

/// Walks an MCAP file (its bytes) into `col`; one cut off before its first message is refused.
pub(crate) fn walk_mcap(path: &Path, bytes: &[u8], mut col: Collector) -> Result<Walked, IoError> {
    let cut = collect_mcap(path, bytes, &mut col)?;
    if let Some(c) = &cut
        && col.messages() == 0
    {
        return Err(before_first(c));
    }
    Ok(Walked {
        col,
        notes: Vec::new(),
        cuts: cut.into_iter().collect(),
        format: "MCAP",
    })
}

fn before_first(c: &Cut) -> IoError {
    IoError::format(
        &c.file,
        format!(
            "the MCAP file is cut off at byte {} before its first message",
            c.at
        ),
    )
}

/// Walks a bare rosbag2 sqlite3 file into `col`.
pub(crate) fn walk_db3(path: &Path, mut col: Collector) -> Result<Walked, IoError> {
    let mut notes = Vec::new();
    collect_db3(path, &mut col, &mut notes)?;
    Ok(Walked {
        col,
        notes,
        cuts: Vec::new(),
        format: "rosbag2 sqlite3",
    })
}

/// One stored message into the collector, the same for both storages: only `cdr` is decoded;
/// other encodings are listed (so topic errors show them) but never decoded.
fn add_message(
    col: &mut Collector,
    topic: &str,
    type_name: &str,
    encoding: &str,
    data: &[u8],
    times: Times,
) {
    if encoding == "cdr" {
        col.add_timed(topic, type_name, Wire::Cdr { little: true }, data, times);
    } else {
        let t = format!("{type_name} ({encoding})");
        col.add_timed(topic, &t, Wire::Cdr { little: true }, &[], times);
    }
}

/// Records longer than this (and than the file) are refused before anything is allocated for
/// them. The streaming reader buffers each record whole, and a record inside a compressed
/// chunk is not bounded by the file's size, so a corrupt length field would otherwise have it
/// allocate whatever the field says (the crate sets no limit by default).
const MCAP_RECORD_LIMIT: usize = 1 << 28;

/// Feeds every intact message of an MCAP file to `col`. A file that ends in the middle of a
/// record (or before its footer) is cut: returns where, after the messages before the cut
/// (which may be none).
pub(crate) fn collect_mcap(
    path: &Path,
    bytes: &[u8],
    col: &mut Collector,
) -> Result<Option<Cut>, IoError> {
    let limit = bytes.len().max(MCAP_RECORD_LIMIT);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_record_length_limit(limit),
    );
    let mut channels = ChannelAccumulator::default();
    let mut rest = bytes;
    let mut messages = 0usize;
    // After the data end record come the summary's copies of schemas and channels.
    let mut data_end = false;
    let corrupt = |messages: usize, e: McapError| {
        IoError::format(
            path,
            format!("corrupt MCAP (after {messages} messages): {e}"),
        )
    };
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(n)) => {
                // Never more than the file holds, whatever the reader asks for.
                let k = n.min(rest.len());
                reader.insert(k).copy_from_slice(&rest[..k]);
                reader.notify_read(k);
                rest = &rest[k..];
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            // The only error the end of the bytes gives: the file is cut off.
            Err(McapError::UnexpectedEof) => {
                let place = if data_end {
                    "after its data section (the summary or footer is missing; every message is intact)".to_string()
                } else {
                    format!("inside its data section, after {messages} intact messages")
                };
                return Ok(Some(Cut {
                    file: path.to_path_buf(),
                    kind: "MCAP file",
                    at: bytes.len(),
                    place,
                }));
            }
            Err(e) => return Err(corrupt(messages, e)),
        };
        if data_end {
            continue;
        }
        match mcap::parse_record(opcode, data).map_err(|e| corrupt(messages, e))? {
            Record::Schema { header, data } => channels
                .add_schema(header, Cow::Owned(data.into_owned()))
                .map_err(|e| corrupt(messages, e))?,
            Record::Channel(c) => channels.add_channel(c).map_err(|e| corrupt(messages, e))?,
            Record::Message { header, data } => {
                let ch = channels.get(header.channel_id).ok_or_else(|| {
                    corrupt(
                        messages,
                        McapError::UnknownChannel(header.sequence, header.channel_id),
                    )
                })?;
                let schema = ch.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("");
                let times = Times {
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    sequence: header.sequence,
                    header_seq: ch
                        .metadata
                        .get(crate::convert::HEADER_SEQ_KEY)
                        .map(String::as_str)
                        == Some(crate::convert::HEADER_SEQ_VALUE),
                };
                add_message(col, &ch.topic, schema, &ch.message_encoding, &data, times);
                messages += 1;
            }
            Record::DataEnd(_) => data_end = true,
            _ => {}
        }
    }
    Ok(None)
}

/// Feeds the messages of a rosbag2 sqlite3 file to `col`, in the order rosbag2 plays them
/// (by timestamp). The schema: `topics(id, name, type, serialization_format, …)` and
/// `messages(id, topic_id, timestamp, data)`, `data` the serialized message as in MCAP.
pub(crate) fn collect_db3(
    path: &Path,
    col: &mut Collector,
    notes: &mut Vec<String>,
) -> Result<(), IoError> {
    let err = |e: rusqlite::Error| {
        IoError::format(
            path,
            format!("cannot read it as a rosbag2 sqlite3 file: {e}"),
        )
    };
    let db = rusqlite::Connection::open_with_flags(
        path,
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(err)?;
    struct Topic {
        name: String,
        type_name: String,
        format: String,
    }
    let mut topics: HashMap<i64, Topic> = HashMap::new();
    let mut stmt = db
        .prepare("SELECT id, name, type, serialization_format FROM topics")
        .map_err(err)?;
    let mut rows = stmt.query([]).map_err(err)?;
    while let Some(r) = rows.next().map_err(err)? {
        let topic = Topic {
            name: r.get(1).map_err(err)?,
            type_name: r.get(2).map_err(err)?,
            format: r.get(3).map_err(err)?,
        };
        topics.insert(r.get(0).map_err(err)?, topic);
    }
    let mut stmt = db
        .prepare("SELECT topic_id, data, timestamp FROM messages ORDER BY timestamp, id")
        .map_err(err)?;
    let mut rows = stmt.query([]).map_err(err)?;
    let mut orphans = 0usize;
    while let Some(r) = rows.next().map_err(err)? {
        let id: i64 = r.get(0).map_err(err)?;
        // Borrowed from SQLite's row buffer: no copy of the message.
        let data =
            r.get_ref(1).map_err(err)?.as_blob().map_err(|e| {
                IoError::format(path, format!("a message's data is not a blob: {e}"))
            })?;
        // rosbag2 stores the receive time; a negative one (corrupt) is kept as 0.
        let stamp: i64 = r.get(2).map_err(err)?;
        let ns = u64::try_from(stamp).unwrap_or(0);
        let times = Times {
            log_time: ns,
            publish_time: ns,
            ..Times::default()
        };
        match topics.get(&id) {
            Some(t) => add_message(col, &t.name, &t.type_name, &t.format, data, times),
            None => orphans += 1,
        }
    }
    if orphans > 0 {
        notes.push(format!(
            "{}: {orphans} messages on topic ids the topics table does not list were skipped",
            path.display()
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_bags_are_read_in_the_order_of_their_number() {
        let dir = tempfile::tempdir().unwrap();
        for k in [10, 2, 0, 1, 11] {
            std::fs::write(dir.path().join(format!("run_{k}.db3")), b"").unwrap();
        }
        std::fs::write(dir.path().join("run_1.mcap"), b"").unwrap();
        let names: Vec<String> = storage_files(dir.path(), "db3")
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "run_0.db3",
                "run_1.db3",
                "run_2.db3",
                "run_10.db3",
                "run_11.db3"
            ]
        );
    }
}
