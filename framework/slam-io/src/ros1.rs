//! ROS1 bag (format v2.0) reader.
//!
//! The container is parsed here rather than with the `rosbag` crate: that crate slices the
//! file at the header's `index_pos` (a panic on a truncated file) and rejects the IndexData
//! records of early 2010 bags, which declare `data_len = 20·count` but hold `12·count` bytes.
//! This reader walks the chunk section record by record, the way `rosbag reindex` does, and
//! never needs the index: connection records are repeated inside every chunk that uses them.
//! So a bag cut off by a crash (or an incomplete copy) is read up to where it is intact.
//!
//! Record layout: `header_len u32 | header (fields: len u32, "name=value") | data_len u32 | data`.
//! Ops: 0x02 message data, 0x03 bag header, 0x04 index data, 0x05 chunk, 0x06 chunk info,
//! 0x07 connection.

use crate::IoError;
use crate::ros::{Collector, Cut, Times};
use crate::rosmsg::Wire;
use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

pub(crate) const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

const OP_MSG: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_INDEX: u8 = 0x04;
const OP_CHUNK: u8 = 0x05;
const OP_CHUNK_INFO: u8 = 0x06;
const OP_CONN: u8 = 0x07;

struct Record<'a> {
    op: u8,
    fields: Fields<'a>,
    data: &'a [u8],
    end: usize,
}

impl<'a> Record<'a> {
    fn field(&self, name: &str) -> Option<&'a [u8]> {
        self.fields
            .iter()
            .find(|(n, _)| *n == name.as_bytes())
            .map(|(_, v)| *v)
    }

    fn u32_field(&self, name: &str) -> Result<u32, String> {
        let v = self
            .field(name)
            .ok_or_else(|| format!("record lacks field '{name}'"))?;
        let a: [u8; 4] = v
            .try_into()
            .map_err(|_| format!("field '{name}' is {} bytes, not 4", v.len()))?;
        Ok(u32::from_le_bytes(a))
    }

    fn u64_field(&self, name: &str) -> Result<u64, String> {
        let v = self
            .field(name)
            .ok_or_else(|| format!("record lacks field '{name}'"))?;
        let a: [u8; 8] = v
            .try_into()
            .map_err(|_| format!("field '{name}' is {} bytes, not 8", v.len()))?;
        Ok(u64::from_le_bytes(a))
    }

    fn str_field(&self, name: &str) -> Result<String, String> {
        let v = self
            .field(name)
            .ok_or_else(|| format!("record lacks field '{name}'"))?;
        Ok(String::from_utf8_lossy(v).into_owned())
    }
}

fn read_u32(buf: &[u8], at: usize) -> Option<u32> {
    let s = buf.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// `name=value` pairs of a record header.
type Fields<'a> = Vec<(&'a [u8], &'a [u8])>;

/// Parses the header fields of a record or the field list of a connection's data.
fn parse_fields(mut h: &[u8]) -> Result<Fields<'_>, String> {
    let mut out = Vec::new();
    while !h.is_empty() {
        let len = read_u32(h, 0).ok_or("truncated header field length")? as usize;
        let f = h
            .get(4..4 + len)
            .ok_or("header field runs past its header")?;
        let eq = f
            .iter()
            .position(|&b| b == b'=')
            .ok_or("header field without '='")?;
        out.push((&f[..eq], &f[eq + 1..]));
        h = &h[4 + len..];
    }
    Ok(out)
}

/// A record's header fields and where its data starts, before the data is bounds-checked
/// (index data repair needs the header even when the declared data length is wrong).
struct Head<'a> {
    op: u8,
    fields: Fields<'a>,
    /// Offset of the data_len field.
    data_len_at: usize,
    data_len: usize,
}

fn parse_head(buf: &[u8], pos: usize) -> Result<Head<'_>, String> {
    let trunc = |what: &str| {
        format!(
            "truncated record at byte {pos}: {what} runs past the end ({} bytes)",
            buf.len()
        )
    };
    let hlen = read_u32(buf, pos).ok_or_else(|| trunc("header length"))? as usize;
    let hstart = pos + 4;
    let header = buf
        .get(hstart..hstart.saturating_add(hlen))
        .ok_or_else(|| trunc("header"))?;
    let fields =
        parse_fields(header).map_err(|e| format!("corrupt record header at byte {pos}: {e}"))?;
    let data_len_at = hstart + hlen;
    let data_len = read_u32(buf, data_len_at).ok_or_else(|| trunc("data length"))? as usize;
    let op = fields
        .iter()
        .find(|(n, _)| *n == b"op")
        .and_then(|(_, v)| if v.len() == 1 { Some(v[0]) } else { None })
        .ok_or_else(|| format!("corrupt record at byte {pos}: no one-byte 'op' field"))?;
    Ok(Head {
        op,
        fields,
        data_len_at,
        data_len,
    })
}

/// Parses one record at `pos` of `buf` (the file or a decompressed chunk).
fn parse_record(buf: &[u8], pos: usize) -> Result<Record<'_>, String> {
    let h = parse_head(buf, pos)?;
    let dstart = h.data_len_at + 4;
    let data = buf
        .get(dstart..dstart.saturating_add(h.data_len))
        .ok_or_else(|| {
            format!(
                "truncated record at byte {pos}: data runs past the end ({} bytes)",
                buf.len()
            )
        })?;
    Ok(Record {
        op: h.op,
        fields: h.fields,
        data,
        end: dstart + h.data_len,
    })
}

fn is_record_start(buf: &[u8], pos: usize, end: usize) -> bool {
    pos == end
        || parse_record(buf, pos).is_ok_and(|r| (OP_MSG..=OP_CONN).contains(&r.op) && r.end <= end)
}

/// Bytes to reserve for a chunk whose header claims `size` bytes from `compressed` bytes. The
/// claim may be corrupt: reserve what the compressed bytes plausibly expand to (laser and
/// odometry chunks compress about 2-4×) and let real output grow the buffer, so one corrupt
/// size field cannot reserve hundreds of MiB up front.
fn reservation(size: usize, compressed: usize) -> usize {
    size.min(compressed.saturating_mul(8)).min(1 << 28)
}

fn decompress(rec: &Record<'_>) -> Result<Vec<u8>, String> {
    let compression = rec.str_field("compression")?;
    let size = rec.u32_field("size")? as usize;
    let mut out = Vec::with_capacity(reservation(size, rec.data.len()));
    let limit = size as u64 + 1;
    let res = match compression.as_str() {
        "none" => {
            out.extend_from_slice(rec.data);
            Ok(())
        }
        "bz2" => bzip2::read::BzDecoder::new(rec.data)
            .take(limit)
            .read_to_end(&mut out)
            .map(drop),
        "lz4" => lz4::Decoder::new(rec.data)
            .and_then(|d| d.take(limit).read_to_end(&mut out))
            .map(drop),
        other => return Err(format!("unsupported chunk compression '{other}'")),
    };
    res.map_err(|e| format!("{compression} chunk does not decompress: {e}"))?;
    if out.len() != size {
        return Err(format!(
            "{compression} chunk decompresses to {} bytes, header says {size}",
            out.len()
        ));
    }
    Ok(out)
}

type Decompressed = Option<Result<Vec<u8>, String>>;

/// Decompresses the chunk records (`None` for other records) on all cores, in order.
fn decompress_chunks(records: &[(usize, Record<'_>)]) -> Vec<Decompressed> {
    let one = |(_, r): &(usize, Record<'_>)| (r.op == OP_CHUNK).then(|| decompress(r));
    let n_chunks = records.iter().filter(|(_, r)| r.op == OP_CHUNK).count();
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(n_chunks);
    if threads <= 1 {
        return records.iter().map(one).collect();
    }
    let per = records.len().div_ceil(threads);
    std::thread::scope(|s| {
        let handles: Vec<_> = records
            .chunks(per)
            .map(|group| {
                (
                    group.len(),
                    s.spawn(move || group.iter().map(one).collect::<Vec<_>>()),
                )
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|(len, h)| {
                h.join()
                    .unwrap_or_else(|_| vec![Some(Err("decompressor failed".to_string())); len])
            })
            .collect()
    })
}

struct Conn {
    topic: String,
    type_name: String,
}

fn parse_conn(rec: &Record<'_>) -> Result<(u32, Conn), String> {
    let id = rec.u32_field("conn")?;
    let header_topic = rec.str_field("topic")?;
    let inner = parse_fields(rec.data).map_err(|e| format!("corrupt connection {id}: {e}"))?;
    let get = |n: &str| {
        inner
            .iter()
            .find(|(k, _)| *k == n.as_bytes())
            .map(|(_, v)| String::from_utf8_lossy(v).into_owned())
    };
    let type_name = get("type").ok_or_else(|| format!("connection {id} has no message type"))?;
    let topic = get("topic").unwrap_or(header_topic);
    Ok((id, Conn { topic, type_name }))
}

#[derive(Default)]
struct Scan {
    conns: HashMap<u32, Conn>,
    col: Collector,
    /// Messages whose connection record had not been seen yet.
    pending: Vec<(u32, Vec<u8>, Times)>,
    /// Message records seen.
    messages: usize,
}

impl Scan {
    fn record(&mut self, rec: &Record<'_>) -> Result<(), String> {
        match rec.op {
            OP_CONN => {
                let (id, c) = parse_conn(rec)?;
                self.conns.entry(id).or_insert(c);
            }
            OP_MSG => {
                self.messages += 1;
                let id = rec.u32_field("conn")?;
                // The record time (sec, nsec), read only when converting: reading needs none.
                let times = if self.col.tape.is_some() {
                    let t = rec.u64_field("time")?;
                    let ns = (t & 0xffff_ffff) * 1_000_000_000 + (t >> 32);
                    Times {
                        log_time: ns,
                        publish_time: ns,
                        ..Times::default()
                    }
                } else {
                    Times::default()
                };
                match self.conns.get(&id) {
                    Some(c) => {
                        self.col
                            .add_timed(&c.topic, &c.type_name, Wire::Ros1, rec.data, times)
                    }
                    None => self.pending.push((id, rec.data.to_vec(), times)),
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// Walks the container and collects the messages per topic, plus notes on repairs.
#[cfg(test)]
pub(crate) fn walk(path: &Path, bytes: &[u8]) -> Result<(Collector, Vec<String>), IoError> {
    walk_bag(path, bytes, Collector::default()).map(|(col, notes, _)| (col, notes))
}

/// Whether the record at `pos` runs past the end of `buf` by its own length fields: the file
/// (or chunk) is cut inside it.
fn is_cut(buf: &[u8], pos: usize) -> bool {
    let Some(hlen) = read_u32(buf, pos) else {
        return true;
    };
    let data_len_at = pos + 4 + hlen as usize;
    match read_u32(buf, data_len_at) {
        None => true,
        Some(dlen) => data_len_at + 4 + dlen as usize > buf.len(),
    }
}

/// Whether a record that the end of `buf` cuts starts at `pos` (its op is known).
fn starts_cut_record(buf: &[u8], pos: usize) -> bool {
    let op = match parse_head(buf, pos) {
        Ok(h) => Some(h.op),
        Err(_) => op_of_cut_header(buf, pos),
    };
    is_cut(buf, pos) && op.is_some_and(|op| (OP_MSG..=OP_CONN).contains(&op))
}

/// The op of a record whose header is cut, from the header fields that are whole: its `op`,
/// or a `compression` field, which only chunks have.
fn op_of_cut_header(buf: &[u8], pos: usize) -> Option<u8> {
    let hlen = read_u32(buf, pos)? as usize;
    let mut h = buf.get(pos + 4..)?;
    h = &h[..hlen.min(h.len())];
    while let Some(len) = read_u32(h, 0) {
        let f = h.get(4..4 + len as usize)?;
        if let Some(v) = f.strip_prefix(b"op=") {
            return (v.len() == 1).then_some(v[0]);
        }
        if f.starts_with(b"compression=") {
            return Some(OP_CHUNK);
        }
        h = &h[4 + len as usize..];
    }
    None
}

/// What the start of a cut chunk's compressed data decodes to. The compressors work in
/// blocks (bz2 up to 900 kB, lz4 64 kB–4 MB) and a block decodes only whole, so this is the
/// blocks before the cut: usually nothing, as a rosbag chunk (768 kB) is one bz2 block.
fn decode_prefix(compression: &str, data: &[u8], size: usize) -> Vec<u8> {
    let mut out = Vec::new();
    let limit = size as u64 + 1;
    // The error is the cut itself; what was decoded before it is kept.
    let _ = match compression {
        "none" => {
            out.extend_from_slice(data);
            Ok(0)
        }
        "bz2" => bzip2::read::BzDecoder::new(data)
            .take(limit)
            .read_to_end(&mut out),
        "lz4" => lz4::Decoder::new(data).and_then(|d| d.take(limit).read_to_end(&mut out)),
        _ => Ok(0),
    };
    out
}

/// A chunk the file is cut in the middle of: the records it holds before the cut.
struct CutChunk {
    number: usize,
    compression: String,
    records: Vec<u8>,
    /// The recorder had not finished it: its header still has the placeholder sizes (0)
    /// rosbag writes when it opens a chunk, and its data runs to the end of the file.
    unfinished: bool,
}

/// At most this much of an unfinished chunk (whose header gives no size) is decompressed;
/// rosbag's chunks are 768 kB.
const UNFINISHED_CHUNK_LIMIT: usize = 1 << 28;

/// Walks the container into `col` (a taping one for `slam convert`): the messages per topic,
/// the notes on repairs, and where the bag is cut off. A bag cut off (no index, or an index
/// beyond the end of the file) is read up to where it is intact: the record the cut falls in
/// is dropped, except for the whole messages of a chunk that can be decoded up to the cut.
pub(crate) fn walk_bag(
    path: &Path,
    bytes: &[u8],
    col: Collector,
) -> Result<(Collector, Vec<String>, Option<Cut>), IoError> {
    let err = |m: String| IoError::format(path, m);
    if !bytes.starts_with(MAGIC) {
        return Err(err(
            "not a ROS bag v2.0 (missing '#ROSBAG V2.0' magic)".into()
        ));
    }
    let before_first = || {
        err(format!(
            "the bag is cut off at byte {} before its first message",
            bytes.len()
        ))
    };
    let mut notes = Vec::new();
    let header = match parse_record(bytes, MAGIC.len()) {
        Ok(h) => h,
        Err(_) if is_cut(bytes, MAGIC.len()) => return Err(before_first()),
        Err(e) => return Err(err(e)),
    };
    if header.op != OP_BAG_HEADER {
        return Err(err(format!(
            "first record has op 0x{:02x}, not a bag header",
            header.op
        )));
    }
    let index_pos = header.u64_field("index_pos").map_err(err)?;
    // A recording that was not closed has no index; a copy cut short places it past the end.
    // Either may end in the middle of a record.
    let open_end = index_pos == 0 || index_pos > bytes.len() as u64;
    let end = if open_end {
        if index_pos == 0 {
            notes.push(
                "bag has no index (recording was not closed); read sequentially to the end".into(),
            );
        }
        bytes.len()
    } else {
        index_pos as usize
    };

    let mut scan = Scan {
        col,
        ..Scan::default()
    };
    let mut records: Vec<(usize, Record<'_>)> = Vec::new();
    let mut repaired_index = 0usize;
    let mut chunks = 0usize;
    // Where the file is cut (chunk section or index), and the chunk it cuts, if any.
    let mut cut_place: Option<String> = None;
    let mut cut_chunk: Option<CutChunk> = None;
    let mut pos = header.end;
    while pos < end {
        let head = match parse_head(bytes, pos) {
            Ok(h) => h,
            Err(_) if open_end && is_cut(bytes, pos) => {
                cut_place = Some(match op_of_cut_header(bytes, pos) {
                    Some(OP_CHUNK) => {
                        format!("inside the header of chunk {} (dropped)", chunks + 1)
                    }
                    Some(OP_INDEX) => {
                        format!("inside an index record after chunk {chunks} (nothing lost)")
                    }
                    _ => format!("inside a record header at byte {pos} (dropped)"),
                });
                break;
            }
            Err(e) => return Err(err(e)),
        };
        if head.op == OP_INDEX {
            // Old writers declared 20 bytes per entry but wrote 12 (time + offset): trust
            // `count` when the declared length does not land on a record boundary.
            let rec = Record {
                op: head.op,
                fields: head.fields,
                data: &[],
                end: 0,
            };
            let ver = rec.u32_field("ver").map_err(err)?;
            let count = rec.u32_field("count").map_err(err)? as usize;
            let declared = head.data_len_at + 4 + head.data_len;
            let by_count = head.data_len_at + 4 + 12 * count;
            pos = if declared <= end
                && (head.data_len == 12 * count || is_record_start(bytes, declared, end))
            {
                declared
            } else if ver == 1
                && by_count <= end
                && (is_record_start(bytes, by_count, end)
                    || open_end && starts_cut_record(bytes, by_count))
            {
                repaired_index += 1;
                by_count
            } else if open_end && declared.min(by_count) > end {
                cut_place = Some(format!(
                    "inside an index record after chunk {chunks} (nothing lost)"
                ));
                break;
            } else {
                return Err(err(format!(
                    "corrupt or truncated index data record at byte {pos} (declares {} bytes for {count} entries)",
                    head.data_len
                )));
            };
            continue;
        }
        let rec = match parse_record(bytes, pos) {
            Ok(r) => r,
            Err(_) if open_end && is_cut(bytes, pos) => {
                if head.op == OP_CHUNK {
                    let rec = Record {
                        op: head.op,
                        fields: head.fields,
                        data: &bytes[head.data_len_at + 4..],
                        end: bytes.len(),
                    };
                    let compression = rec.str_field("compression").map_err(err)?;
                    let size = rec.u32_field("size").map_err(err)? as usize;
                    cut_chunk = Some(CutChunk {
                        number: chunks + 1,
                        records: decode_prefix(&compression, rec.data, size),
                        compression,
                        unfinished: false,
                    });
                } else {
                    cut_place = Some(format!(
                        "inside a record at byte {pos} (op 0x{:02x}; dropped)",
                        head.op
                    ));
                }
                break;
            }
            Err(e) => return Err(err(e)),
        };
        if rec.end > end {
            return Err(err(format!(
                "record at byte {pos} runs past the chunk section (ends at byte {end})"
            )));
        }
        if open_end
            && rec.op == OP_CHUNK
            && rec.data.is_empty()
            && rec.end < end
            && rec.u32_field("size") == Ok(0)
        {
            // A recording stopped by a crash: its last chunk was never closed, so its data
            // follows the header unframed, to the end of the file.
            let compression = rec.str_field("compression").map_err(err)?;
            cut_chunk = Some(CutChunk {
                number: chunks + 1,
                records: decode_prefix(&compression, &bytes[rec.end..], UNFINISHED_CHUNK_LIMIT),
                compression,
                unfinished: true,
            });
            break;
        }
        match rec.op {
            OP_CHUNK => chunks += 1,
            OP_MSG | OP_CONN => {}
            OP_CHUNK_INFO | OP_BAG_HEADER => {
                pos = rec.end;
                continue;
            }
            other => {
                return Err(err(format!(
                    "unknown record op 0x{other:02x} at byte {pos}"
                )));
            }
        }
        let next = rec.end;
        records.push((pos, rec));
        pos = next;
    }

    if index_pos != 0 && open_end && cut_place.is_none() && cut_chunk.is_none() {
        // The index is beyond the end of the file, which ends where a record starts.
        cut_place = Some(format!("after chunk {chunks}, between two records"));
    }
    if !open_end {
        // The index is not needed: a file cut inside it lost nothing.
        let mut p = end;
        if p == bytes.len() {
            cut_place = Some("where its index section starts (every chunk is intact)".into());
        }
        while p < bytes.len() {
            p = match parse_record(bytes, p) {
                Ok(r) => r.end,
                Err(_) if is_cut(bytes, p) => {
                    cut_place = Some("inside its index section (every chunk is intact)".into());
                    break;
                }
                Err(e) => return Err(err(format!("index section: {e}"))),
            };
        }
        let declared = header.u32_field("chunk_count").map_err(err)? as usize;
        if chunks != declared {
            return Err(err(format!(
                "bag header declares {declared} chunks but the chunk section holds {chunks}"
            )));
        }
    }

    // Decompression (bz2 is ~25 MB/s) dominates reading time and chunks are independent.
    let decompressed = decompress_chunks(&records);
    for ((pos, rec), data) in records.iter().zip(decompressed) {
        let pos = *pos;
        match data {
            None => scan.record(rec).map_err(err)?,
            Some(data) => {
                let data = data.map_err(|e| err(format!("chunk at byte {pos}: {e}")))?;
                let mut p = 0;
                while p < data.len() {
                    let inner = parse_record(&data, p)
                        .map_err(|e| err(format!("in chunk at byte {pos}: {e}")))?;
                    scan.record(&inner)
                        .map_err(|e| err(format!("in chunk at byte {pos}: {e}")))?;
                    p = inner.end;
                }
            }
        }
    }
    if let Some(c) = cut_chunk {
        // The whole records before the cut; the one it falls in is dropped.
        let before = scan.messages;
        let mut p = 0;
        while p < c.records.len() && !is_cut(&c.records, p) {
            let inner = parse_record(&c.records, p)
                .map_err(|e| err(format!("in chunk {} (cut off): {e}", c.number)))?;
            scan.record(&inner)
                .map_err(|e| err(format!("in chunk {} (cut off): {e}", c.number)))?;
            p = inner.end;
        }
        let kept = scan.messages - before;
        let unfinished = if c.unfinished {
            ", left unfinished by the recorder"
        } else {
            ""
        };
        let n = c.number;
        cut_place = Some(match (c.compression.as_str(), kept) {
            ("none", _) => format!(
                "inside chunk {n} (uncompressed{unfinished}), of which {kept} whole messages were kept"
            ),
            (z, 0) => format!(
                "inside chunk {n} ({z}{unfinished}), dropped since it does not decompress without its end"
            ),
            (z, _) => format!(
                "inside chunk {n} ({z}{unfinished}), of which the {kept} messages in the blocks that decompress were kept"
            ),
        });
    }
    let cut = cut_place.map(|place| Cut {
        file: path.to_path_buf(),
        kind: "bag",
        at: bytes.len(),
        place,
    });
    if cut.is_some() && scan.messages == 0 {
        return Err(before_first());
    }
    if repaired_index > 0 {
        notes.push(format!(
            "bag index was inconsistent ({repaired_index} IndexData records declare more bytes than they hold) and was rebuilt by scanning the chunks sequentially"
        ));
    }
    let pending = std::mem::take(&mut scan.pending);
    let mut orphans = 0usize;
    for (id, data, times) in pending {
        match scan.conns.get(&id) {
            Some(c) => scan
                .col
                .add_timed(&c.topic, &c.type_name, Wire::Ros1, &data, times),
            None => orphans += 1,
        }
    }
    if orphans > 0 {
        notes.push(format!(
            "{orphans} messages on undeclared connections were skipped"
        ));
    }
    Ok((scan.col, notes, cut))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk<'a>(compression: &'a [u8], size: &'a [u8; 4], data: &'a [u8]) -> Record<'a> {
        Record {
            op: OP_CHUNK,
            fields: vec![(b"compression", compression), (b"size", size)],
            data,
            end: 0,
        }
    }

    #[test]
    fn a_corrupt_chunk_size_is_refused_without_reserving_it() {
        let payload = vec![7u8; 4096];
        let mut enc = lz4::EncoderBuilder::new().build(Vec::new()).unwrap();
        std::io::Write::write_all(&mut enc, &payload).unwrap();
        let (compressed, r) = enc.finish();
        r.unwrap();
        // The size field claims 4 GiB; the chunk really holds 4 KiB.
        let size = u32::MAX.to_le_bytes();
        let err = decompress(&chunk(b"lz4", &size, &compressed)).unwrap_err();
        assert!(
            err.contains("decompresses to 4096 bytes, header says 4294967295"),
            "{err}"
        );
        let right = 4096u32.to_le_bytes();
        assert_eq!(
            decompress(&chunk(b"lz4", &right, &compressed)).unwrap(),
            payload
        );
        // What is reserved before decompressing: bounded by the compressed bytes, not the claim.
        assert!(reservation(u32::MAX as usize, compressed.len()) <= 8 * compressed.len());
    }
}
