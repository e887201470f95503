//! `slam convert`: any ROS log the readers read (ROS1 bag, MCAP, rosbag2 sqlite3 or directory)
//! written as a rosbag2-style MCAP file: CDR messages, ros2msg schemas, zstd (or lz4, or no)
//! chunks, written with the `mcap` crate's writer.
//!
//! What is carried over: every message of the three types the reader decodes
//! (`sensor_msgs/LaserScan`, `nav_msgs/Odometry`, `tf2_msgs/TFMessage` or tf1's
//! `tf/tfMessage`), on every topic of those types, whole (every field, intensities and
//! covariances included), in container order, with the topic and frame names, header stamps
//! and record (log) times as recorded. A ROS1 `header.seq`, which ROS 2 headers lack, goes into
//! the MCAP message's `sequence` field, and the channel says so ([`HEADER_SEQ_KEY`]): it is the
//! recording order the reader's acquisition-order detection needs. Topics of other types are
//! dropped (and listed in [`Converted::dropped`]), as are a ROS1 bag's connection headers
//! (callerid, latching), which ROS 2 has no place for.
//!
//! The CDR encoding is the reader's own layout (rosmsg.rs) inverted: the three layouts are
//! small and fixed.

use crate::ros::{Collector, Kind, Taped, Walked};
use crate::rosmsg::{MsgReader, Wire};
use crate::{IoError, ReadOptions};
use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::Path;

/// Channel metadata key of an MCAP channel whose messages carry their ROS1 `header.seq` in the
/// MCAP `sequence` field (a converted ROS1 bag), with [`HEADER_SEQ_VALUE`].
pub const HEADER_SEQ_KEY: &str = "slam.header_seq";
pub const HEADER_SEQ_VALUE: &str = "mcap_sequence";

/// Chunk compression of the MCAP file written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Compression {
    #[default]
    Zstd,
    Lz4,
    None,
}

impl std::str::FromStr for Compression {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "zstd" => Ok(Compression::Zstd),
            "lz4" => Ok(Compression::Lz4),
            "none" => Ok(Compression::None),
            _ => Err(format!("compression `{s}`: expected zstd, lz4 or none")),
        }
    }
}

/// What a conversion wrote and dropped.
#[derive(Clone, Debug, Default)]
pub struct Converted {
    /// The source's format, as `slam inspect` names it.
    pub format: String,
    /// Topics written: name, type written, messages.
    pub topics: Vec<(String, String, usize)>,
    /// Topics dropped (of a type the reader does not decode): name, type, messages.
    pub dropped: Vec<(String, String, usize)>,
    /// Notes of the source's reader (a cut-off container, say).
    pub notes: Vec<String>,
    pub bytes: usize,
}

/// Converts the log at `input` into the MCAP file `output`, written atomically. Refuses to
/// write over (or into) its input, and a source the reader cannot read (no scan topic, say),
/// with the reader's own error.
pub fn convert(
    input: &Path,
    output: &Path,
    compression: Compression,
) -> Result<Converted, IoError> {
    refuse_overwrite(input, output)?;
    // The readers' own dispatch: the same containers walked, the same inputs refused.
    let Walked {
        mut col,
        notes,
        cuts,
        format: name,
    } = match crate::open(input)? {
        crate::Opened::Ros(c) => crate::ros::walk(input, &c, Collector::taping())?,
        crate::Opened::Carmen(_) | crate::Opened::CarmenGz(_) => {
            return Err(IoError::format(
                input,
                "a CARMEN log cannot be converted yet: `slam convert` reads ROS logs (ROS1 bag, MCAP, rosbag2)",
            ));
        }
    };
    let tape = col.tape.take().unwrap_or_default();
    let names: Vec<(String, String, Option<Kind>)> = (0..col.streams().len())
        .map(|i| {
            let (n, t, k) = col.topic(i);
            (n.to_owned(), t.to_owned(), k)
        })
        .collect();
    let streams = col.streams();
    // Refuse what `slam run` cannot read, with its error (and learn its notes).
    let (log, _) =
        crate::ros::assemble_cut(input, name, col, &ReadOptions::as_recorded(), notes, cuts)?;
    let bytes = write_mcap(input, &tape, &names, compression)?;
    crate::atomic_write(output, &bytes).map_err(|e| IoError::io(output, &e))?;
    let mut out = Converted {
        format: name.to_owned(),
        notes: log.notes,
        bytes: bytes.len(),
        ..Default::default()
    };
    for ((n, t, k), s) in names.iter().zip(&streams) {
        match k {
            Some(k) => out
                .topics
                .push((n.clone(), schema_name(*k).to_owned(), s.messages)),
            None => out.dropped.push((n.clone(), t.clone(), s.messages)),
        }
    }
    Ok(out)
}

/// The output may not be the input, nor lie inside an input directory (it would become one of
/// its storage files).
fn refuse_overwrite(input: &Path, output: &Path) -> Result<(), IoError> {
    let canon_in = input.canonicalize().map_err(|e| IoError::io(input, &e))?;
    let canon_out = match output.canonicalize() {
        Ok(p) => p,
        // Not there yet: its directory, if that exists, plus its name.
        Err(_) => match (output.parent(), output.file_name()) {
            (Some(d), Some(n)) => {
                let d = if d.as_os_str().is_empty() {
                    Path::new(".")
                } else {
                    d
                };
                d.canonicalize()
                    .map(|d| d.join(n))
                    .unwrap_or_else(|_| output.to_path_buf())
            }
            _ => output.to_path_buf(),
        },
    };
    if canon_out == canon_in {
        return Err(IoError::format(
            output,
            "is the input: refusing to overwrite the log being converted",
        ));
    }
    if canon_in.is_dir() && canon_out.starts_with(&canon_in) {
        return Err(IoError::format(
            output,
            format!(
                "lies inside the input bag directory {}: it would become one of its storage files",
                input.display()
            ),
        ));
    }
    if output.is_dir() {
        return Err(IoError::format(
            output,
            "is a directory: give the path of the MCAP file to write",
        ));
    }
    Ok(())
}

fn schema_name(kind: Kind) -> &'static str {
    match kind {
        Kind::Scan => "sensor_msgs/msg/LaserScan",
        Kind::Odom => "nav_msgs/msg/Odometry",
        Kind::Tf => "tf2_msgs/msg/TFMessage",
    }
}

const SEPARATOR: &str =
    "================================================================================\n";

/// The ros2msg text of a message type with its dependencies, as rosbag2 writes it.
fn schema_text(kind: Kind) -> String {
    const TIME: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
    const HEADER: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
    const VECTOR3: &str = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n";
    const QUATERNION: &str =
        "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
    let parts: Vec<&str> = match kind {
        Kind::Scan => vec![
            "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\nfloat32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\nfloat32[] ranges\nfloat32[] intensities\n",
            HEADER,
            TIME,
        ],
        Kind::Odom => vec![
            "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
            HEADER,
            TIME,
            "MSG: geometry_msgs/PoseWithCovariance\ngeometry_msgs/Pose pose\nfloat64[36] covariance\n",
            "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
            "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n",
            QUATERNION,
            "MSG: geometry_msgs/TwistWithCovariance\ngeometry_msgs/Twist twist\nfloat64[36] covariance\n",
            "MSG: geometry_msgs/Twist\ngeometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
            VECTOR3,
        ],
        Kind::Tf => vec![
            "geometry_msgs/TransformStamped[] transforms\n",
            "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
            HEADER,
            TIME,
            "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
            VECTOR3,
            QUATERNION,
        ],
    };
    parts.join(SEPARATOR)
}

/// The MCAP file of the taped messages of known kinds, in container order.
fn write_mcap(
    input: &Path,
    tape: &[Taped],
    topics: &[(String, String, Option<Kind>)],
    compression: Compression,
) -> Result<Vec<u8>, IoError> {
    let fail = |e: mcap::McapError| IoError::format(input, format!("writing the MCAP file: {e}"));
    let options = mcap::WriteOptions::new()
        .compression(match compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        })
        .profile("ros2")
        .library("slam convert")
        // One thread: the same bytes on every machine.
        .compression_threads(0);
    let mut w = options.create(Cursor::new(Vec::new())).map_err(fail)?;
    // A channel carries header.seq in its sequence field when every message of it does: ROS1
    // scans and odometry, or an already converted file's.
    let mut header_seq = vec![true; topics.len()];
    for m in tape {
        header_seq[m.topic] &= m.wire == Wire::Ros1 || m.times.header_seq;
    }
    let mut schemas: BTreeMap<&'static str, u16> = BTreeMap::new();
    let mut channels: Vec<Option<u16>> = vec![None; topics.len()];
    for (i, (name, _, kind)) in topics.iter().enumerate() {
        let Some(kind) = *kind else { continue };
        let schema = match schemas.get(schema_name(kind)) {
            Some(&id) => id,
            None => {
                let id = w
                    .add_schema(schema_name(kind), "ros2msg", schema_text(kind).as_bytes())
                    .map_err(fail)?;
                schemas.insert(schema_name(kind), id);
                id
            }
        };
        let mut metadata = BTreeMap::new();
        if header_seq[i] && kind != Kind::Tf {
            metadata.insert(HEADER_SEQ_KEY.to_owned(), HEADER_SEQ_VALUE.to_owned());
        } else {
            header_seq[i] = false;
        }
        channels[i] = Some(
            w.add_channel(schema, name, "cdr", &metadata)
                .map_err(fail)?,
        );
    }
    let mut count = vec![0usize; topics.len()];
    for m in tape {
        let (Some(channel), Some(kind)) = (channels[m.topic], topics[m.topic].2) else {
            continue;
        };
        count[m.topic] += 1;
        let (data, seq) = reencode(kind, m.wire, &m.data).map_err(|e| {
            IoError::format(
                input,
                format!("message {} on {}: {e}", count[m.topic], topics[m.topic].0),
            )
        })?;
        let sequence = match (header_seq[m.topic], m.times.header_seq) {
            (true, false) => seq.unwrap_or(0),
            _ => m.times.sequence,
        };
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time: m.times.log_time,
            publish_time: m.times.publish_time,
        };
        w.write_to_known_channel(&header, &data).map_err(fail)?;
    }
    w.finish().map_err(fail)?;
    Ok(w.into_inner().into_inner())
}

/// CDR (little-endian, encapsulation 0x0001) written the way [`MsgReader`] reads it: each
/// primitive aligned to its size from the end of the 4-byte encapsulation header.
struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    fn new(capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(capacity + 8);
        buf.extend_from_slice(&[0, 1, 0, 0]);
        CdrWriter { buf }
    }

    fn align(&mut self, n: usize) {
        let rel = self.buf.len() - 4;
        let pad = (n - rel % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// Length with the terminating NUL, the bytes, the NUL.
    fn string(&mut self, s: &[u8]) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s);
        self.buf.push(0);
    }

    fn f32_seq(&mut self, v: &[f32]) {
        self.u32(v.len() as u32);
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }
}

/// Copies a header: returns its ROS1 seq.
fn header(r: &mut MsgReader<'_>, w: &mut CdrWriter) -> Result<Option<u32>, String> {
    let (seq, sec, nsec, frame) = r.header_raw()?;
    let sec = i32::try_from(sec)
        .map_err(|_| format!("stamp {sec} s does not fit a ROS 2 time (int32 seconds)"))?;
    w.i32(sec);
    w.u32(nsec);
    w.string(frame.as_bytes());
    Ok(seq)
}

fn f64s(r: &mut MsgReader<'_>, w: &mut CdrWriter, n: usize) -> Result<(), String> {
    for _ in 0..n {
        w.f64(r.f64()?);
    }
    Ok(())
}

/// One message of `kind` in `wire` format, whole, as CDR; with its ROS1 header.seq (of its
/// first transform for a TFMessage).
fn reencode(kind: Kind, wire: Wire, data: &[u8]) -> Result<(Vec<u8>, Option<u32>), String> {
    let mut r = match wire {
        Wire::Ros1 => MsgReader::ros1(data),
        Wire::Cdr { .. } => MsgReader::cdr(data)?,
    };
    let mut w = CdrWriter::new(data.len());
    let seq = match kind {
        Kind::Scan => {
            let seq = header(&mut r, &mut w)?;
            for _ in 0..7 {
                w.f32(r.f32()?);
            }
            w.f32_seq(&r.f32_seq()?);
            // The reader does not need intensities; a message that ends before them has none.
            let intensities = if r.remaining() == 0 {
                Vec::new()
            } else {
                r.f32_seq()?
            };
            w.f32_seq(&intensities);
            seq
        }
        Kind::Odom => {
            let seq = header(&mut r, &mut w)?;
            w.string(r.string()?.as_bytes());
            // pose (7), its covariance (36), twist (6), its covariance (36)
            f64s(&mut r, &mut w, 7 + 36 + 6 + 36)?;
            seq
        }
        Kind::Tf => {
            let n = r.u32()?;
            w.u32(n);
            let mut first = None;
            for k in 0..n {
                let seq = header(&mut r, &mut w)?;
                if k == 0 {
                    first = seq;
                }
                w.string(r.string()?.as_bytes());
                f64s(&mut r, &mut w, 7)?;
            }
            first
        }
    };
    Ok((w.buf, seq))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_written_is_read_back_by_the_reader() {
        let mut w = CdrWriter::new(0);
        w.i32(5);
        w.u32(500_000_000);
        w.string(b"ab");
        w.f64(1.25);
        let mut r = MsgReader::cdr(&w.buf).unwrap();
        let (stamp, frame, _) = r.header().unwrap();
        assert_eq!((stamp, frame.as_str()), (5.5, "ab"));
        assert_eq!(r.f64().unwrap(), 1.25);
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn schemas_list_every_dependency_once() {
        let t = schema_text(Kind::Odom);
        for dep in [
            "MSG: std_msgs/Header",
            "MSG: geometry_msgs/Point",
            "MSG: geometry_msgs/Vector3",
        ] {
            assert_eq!(t.matches(dep).count(), 1, "{dep} in\n{t}");
        }
        assert!(schema_text(Kind::Tf).starts_with("geometry_msgs/TransformStamped[] transforms"));
    }

    #[test]
    fn record_times_stamps_and_recording_order_are_carried_over() {
        let bag = slam_core::datasets::require_dataset("bags/benchmark/aces.orig.bag");
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("aces.mcap");
        let c = convert(&bag, &out, Compression::Lz4).unwrap();
        assert!(c.dropped.is_empty() && c.topics.len() == 4, "{c:?}");
        let bytes = std::fs::read(&bag).unwrap();
        let (mut src, _, _) = crate::ros1::walk_bag(&bag, &bytes, Collector::taping()).unwrap();
        let mut conv = Collector::taping();
        let mcap = std::fs::read(&out).unwrap();
        assert!(
            crate::ros2::collect_mcap(&out, &mcap, &mut conv)
                .unwrap()
                .is_none()
        );
        let (a, b) = (src.tape.take().unwrap(), conv.tape.take().unwrap());
        assert_eq!(a.len(), b.len());
        let mut seqs = 0;
        for (x, y) in a.iter().zip(&b) {
            let (name, _, kind) = src.topic(x.topic);
            assert_eq!(name, conv.topic(y.topic).0);
            assert_eq!(x.times.log_time, y.times.log_time);
            // The record time was read: ACES is recorded from 70.18 s on, in nanoseconds.
            assert!(x.times.log_time >= 70_179_699_000, "{:?}", x.times);
            let kind = kind.unwrap();
            let (_, seq) = reencode(kind, x.wire, &x.data).unwrap();
            if kind != Kind::Tf {
                assert!(y.times.header_seq);
                assert_eq!(Some(y.times.sequence), seq);
                seqs += 1;
            }
            // The stamps and every other field: the CDR written is what re-encoding gives.
            assert_eq!(reencode(kind, y.wire, &y.data).unwrap().0, y.data);
        }
        assert_eq!(seqs, 7374 + 7375);
    }
}
