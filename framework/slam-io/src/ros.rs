//! What ROS1 bags and ROS2 MCAP files have in common once their containers are opened:
//! messages grouped by topic, then topic selection, odometry (from an Odometry topic or from
//! the odom→base transform in `/tf`), the laser's mounting offset from `/tf_static` (or
//! `/tf`), and sorting. The container readers only feed [`Collector`]; [`walk`] picks the
//! reader of a container's form, for `read_log` and `slam convert` alike.

use crate::rosmsg::{self, MsgReader, OdomMsg, TfMsg, Wire};
use crate::{Detect, IoError, LaserScan, Log, Odometry, ReadOptions};
use slam_core::Pose2;
use std::collections::{HashMap, HashSet};
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kind {
    Scan,
    Odom,
    Tf,
}

/// Maps a ROS1 (`pkg/Type`) or ROS2 (`pkg/msg/Type`) type name to what we can decode.
pub(crate) fn kind_of(type_name: &str) -> Option<Kind> {
    match type_name.replace("/msg/", "/").as_str() {
        "sensor_msgs/LaserScan" => Some(Kind::Scan),
        "nav_msgs/Odometry" => Some(Kind::Odom),
        "tf2_msgs/TFMessage" | "tf/tfMessage" => Some(Kind::Tf),
        _ => None,
    }
}

#[derive(Clone)]
pub(crate) struct Topic {
    pub name: String,
    pub type_name: String,
    pub kind: Option<Kind>,
    pub count: usize,
    scans: Vec<rosmsg::ScanMsg>,
    odoms: Vec<OdomMsg>,
    tfs: Vec<TfMsg>,
    /// First decoding failure; only fatal if the topic is used.
    error: Option<String>,
}

/// What a container says of one message besides its bytes: its record (log) and publish times
/// in nanoseconds and its MCAP sequence number.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct Times {
    pub log_time: u64,
    pub publish_time: u64,
    pub sequence: u32,
    /// `sequence` is the message's ROS1 `header.seq` (an MCAP file written by `slam convert`
    /// from a ROS1 bag; see [`crate::convert::HEADER_SEQ_KEY`]): it gives the recording order.
    pub header_seq: bool,
}

/// One message as the container holds it, kept for `slam convert`.
#[derive(Clone)]
pub(crate) struct Taped {
    /// Index into the collector's topics.
    pub topic: usize,
    pub times: Times,
    pub wire: Wire,
    pub data: Vec<u8>,
}

/// Accumulates decoded messages per topic, in container order.
#[derive(Clone, Default)]
pub(crate) struct Collector {
    topics: Vec<Topic>,
    by_name: HashMap<String, usize>,
    /// When set, every message as the container holds it, in container order (for
    /// `slam convert`; reading never sets it).
    pub tape: Option<Vec<Taped>>,
}

impl Collector {
    /// A collector that also keeps every message's bytes and times ([`Collector::tape`]).
    pub fn taping() -> Collector {
        Collector {
            tape: Some(Vec::new()),
            ..Default::default()
        }
    }

    /// Name, type and kind of topic `i` (an index of [`Taped::topic`]).
    pub fn topic(&self, i: usize) -> (&str, &str, Option<Kind>) {
        let t = &self.topics[i];
        (&t.name, &t.type_name, t.kind)
    }

    pub fn add_timed(
        &mut self,
        topic: &str,
        type_name: &str,
        wire: Wire,
        data: &[u8],
        times: Times,
    ) {
        let idx = match self.by_name.get(topic) {
            Some(&i) => i,
            None => {
                self.topics.push(Topic {
                    name: topic.to_string(),
                    type_name: type_name.to_string(),
                    kind: kind_of(type_name),
                    count: 0,
                    scans: Vec::new(),
                    odoms: Vec::new(),
                    tfs: Vec::new(),
                    error: None,
                });
                self.by_name
                    .insert(topic.to_string(), self.topics.len() - 1);
                self.topics.len() - 1
            }
        };
        if let Some(tape) = &mut self.tape {
            tape.push(Taped {
                topic: idx,
                times,
                wire,
                data: data.to_vec(),
            });
        }
        let t = &mut self.topics[idx];
        t.count += 1;
        let Some(kind) = t.kind else { return };
        let seq = times.header_seq.then_some(times.sequence);
        if t.error.is_some() {
            return;
        }
        let reader = match wire {
            Wire::Ros1 => Ok(MsgReader::ros1(data)),
            Wire::Cdr { .. } => MsgReader::cdr(data),
        };
        let res = reader.and_then(|mut r| match kind {
            Kind::Scan => rosmsg::decode_scan(&mut r).map(|mut m| {
                m.seq = seq.or(m.seq);
                t.scans.push(m)
            }),
            Kind::Odom => rosmsg::decode_odom(&mut r).map(|mut m| {
                m.seq = seq.or(m.seq);
                t.odoms.push(m)
            }),
            Kind::Tf => rosmsg::decode_tf(&mut r).map(|v| t.tfs.extend(v)),
        });
        if let Err(e) = res {
            t.error = Some(format!("message {} on {}: {e}", t.count, t.name));
        }
    }

    /// Every topic with its type and message count, in the order first seen.
    pub fn streams(&self) -> Vec<crate::Stream> {
        self.topics
            .iter()
            .map(|t| crate::Stream {
                name: t.name.clone(),
                type_name: t.type_name.clone(),
                messages: t.count,
            })
            .collect()
    }

    /// Messages added, decoded or not.
    pub fn messages(&self) -> usize {
        self.topics.iter().map(|t| t.count).sum()
    }

    /// Removes a topic entirely (tests use it to exercise the tf fallback on real data).
    #[cfg(test)]
    pub fn remove_topic(&mut self, name: &str) {
        self.topics.retain(|t| t.name != name);
        self.by_name = self
            .topics
            .iter()
            .enumerate()
            .map(|(i, t)| (t.name.clone(), i))
            .collect();
    }

    fn listing(&self) -> String {
        if self.topics.is_empty() {
            return "the file has no messages".into();
        }
        let v: Vec<String> = self
            .topics
            .iter()
            .map(|t| format!("{} [{}] ({})", t.name, t.type_name, t.count))
            .collect();
        format!("topics: {}", v.join(", "))
    }

    /// Picks the topic named in the options, or the single topic of `kind`.
    /// `Ok(None)` only when no topic of that kind exists and none was requested.
    fn select(
        &self,
        path: &Path,
        requested: Option<&str>,
        kind: Kind,
        what: &str,
        option: &str,
    ) -> Result<Option<usize>, IoError> {
        if let Some(name) = requested {
            let found = self.topics.iter().position(|t| {
                t.name == name || t.name.trim_start_matches('/') == name.trim_start_matches('/')
            });
            return match found {
                Some(i) if self.topics[i].kind == Some(kind) => Ok(Some(i)),
                Some(i) => Err(IoError::format(
                    path,
                    format!(
                        "{option} {name} has type {}, not {what}",
                        self.topics[i].type_name
                    ),
                )),
                None => Err(IoError::format(
                    path,
                    format!("{option} {name} not found; {}", self.listing()),
                )),
            };
        }
        let candidates: Vec<usize> = (0..self.topics.len())
            .filter(|&i| self.topics[i].kind == Some(kind))
            .collect();
        match candidates.as_slice() {
            [] => Ok(None),
            [i] => Ok(Some(*i)),
            many => {
                let names: Vec<&str> = many.iter().map(|&i| self.topics[i].name.as_str()).collect();
                Err(IoError::format(
                    path,
                    format!(
                        "several {what} topics ({}); choose one with {option}",
                        names.join(", ")
                    ),
                ))
            }
        }
    }

    fn checked(&self, path: &Path, i: usize) -> Result<&Topic, IoError> {
        let t = &self.topics[i];
        match &t.error {
            Some(e) => Err(IoError::format(path, e.clone())),
            None => Ok(t),
        }
    }
}

/// Where a container that was cut off (a recording stopped by a crash, an incomplete copy)
/// ends: the reader kept what was intact before it.
pub(crate) struct Cut {
    pub file: std::path::PathBuf,
    /// "bag", "MCAP file".
    pub kind: &'static str,
    /// The file's length: the byte it is cut off at.
    pub at: usize,
    /// Where in the container, and what was kept of the record the cut falls in.
    pub place: String,
}

impl Cut {
    /// The note for `log`, with the figures of what was read.
    fn note(&self, log: &Log) -> String {
        let (first, last) = log
            .scans
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| {
                (a.min(s.stamp), b.max(s.stamp))
            });
        let span = if log.scans.is_empty() {
            0.0
        } else {
            last - first
        };
        format!(
            "the {} {} is cut off at byte {} {}; read what is intact before it: {} scans over the first {span:.1} s",
            self.kind,
            self.file.display(),
            self.at,
            self.place,
            log.scans.len(),
        )
    }
}

/// [`assemble`] for containers that may have been cut off: a note for each cut, and an error
/// (no scan topic, say) says the file was cut, since that is likely why.
pub(crate) fn assemble_cut(
    path: &Path,
    format: &str,
    col: Collector,
    opts: &ReadOptions,
    notes: Vec<String>,
    cuts: Vec<Cut>,
) -> Result<(Log, Vec<crate::Stream>), IoError> {
    let streams = col.streams();
    let mut log = assemble(path, format, col, opts, notes).map_err(|e| match cuts.first() {
        Some(c) => e.context(&format!(
            "(the {} {} is cut off at byte {})",
            c.kind,
            c.file.display(),
            c.at
        )),
        None => e,
    })?;
    for c in &cuts {
        let note = c.note(&log);
        log.notes.push(note);
    }
    Ok((log, streams))
}

/// A ROS log as [`crate::open`] finds it: a ROS1 bag or an MCAP file read whole, a rosbag2
/// sqlite3 file (SQLite reads it itself) or a rosbag2 directory.
pub(crate) enum Container {
    Ros1Bag(Vec<u8>),
    Mcap(Vec<u8>),
    Db3,
    Dir,
}

/// A ROS container walked: its messages, the reader's notes (repairs, skipped messages),
/// where it is cut off, and the format's display name (`Log::source`, `slam convert`).
pub(crate) struct Walked {
    pub col: Collector,
    pub notes: Vec<String>,
    pub cuts: Vec<Cut>,
    pub format: &'static str,
}

/// Walks a ROS container of any form into `col` (a taping one for `slam convert`). The one
/// dispatch the readers and the converter share, so both refuse the same inputs (both storages
/// in one rosbag2 directory, an MCAP file cut off before its first message) with one error.
pub(crate) fn walk(path: &Path, container: &Container, col: Collector) -> Result<Walked, IoError> {
    match container {
        Container::Ros1Bag(bytes) => {
            let (col, notes, cut) = crate::ros1::walk_bag(path, bytes, col)?;
            Ok(Walked {
                col,
                notes,
                cuts: cut.into_iter().collect(),
                format: "ROS1 bag",
            })
        }
        Container::Mcap(bytes) => crate::ros2::walk_mcap(path, bytes, col),
        Container::Db3 => crate::ros2::walk_db3(path, col),
        Container::Dir => crate::ros2::walk_dir(path, col),
    }
}

impl Walked {
    /// The [`Log`] and every stream, as [`assemble_cut`] makes them.
    pub fn assemble(
        self,
        path: &Path,
        opts: &ReadOptions,
    ) -> Result<(Log, Vec<crate::Stream>), IoError> {
        assemble_cut(path, self.format, self.col, opts, self.notes, self.cuts)
    }
}

/// A transform link child→parent: either fixed or a time series.
struct Link {
    parent: String,
    samples: Vec<(f64, Pose2)>,
    is_static: bool,
}

impl Link {
    fn varies(&self) -> bool {
        let Some((_, first)) = self.samples.first() else {
            return false;
        };
        self.samples.iter().any(|(_, p)| p != first)
    }
}

/// Turns collected topics into a [`Log`]. `format` is for `Log::source`, e.g. "ROS1 bag".
pub(crate) fn assemble(
    path: &Path,
    format: &str,
    col: Collector,
    opts: &ReadOptions,
    mut notes: Vec<String>,
) -> Result<Log, IoError> {
    let mut detections = Vec::new();
    let scan_i = col
        .select(
            path,
            opts.scan_topic.as_deref(),
            Kind::Scan,
            "sensor_msgs/LaserScan",
            "--scan-topic",
        )?
        .ok_or_else(|| {
            IoError::format(
                path,
                format!("no sensor_msgs/LaserScan topic; {}", col.listing()),
            )
        })?;
    let odom_i = col.select(
        path,
        opts.odom_topic.as_deref(),
        Kind::Odom,
        "nav_msgs/Odometry",
        "--odom-topic",
    )?;

    let mut col = col;
    col.checked(path, scan_i)?;
    let scan_name = col.topics[scan_i].name.clone();
    // Moved out, not cloned: a long log's scans are the bulk of the memory.
    let raw_scans = std::mem::take(&mut col.topics[scan_i].scans);
    let Some(laser_frame) = raw_scans.first().map(|m| &m.frame_id) else {
        return Err(IoError::format(
            path,
            format!("scan topic {scan_name} has no messages"),
        ));
    };
    let laser_frame = laser_frame.clone();
    let other_frames: HashSet<&str> = raw_scans
        .iter()
        .map(|m| m.frame_id.as_str())
        .filter(|f| *f != laser_frame)
        .collect();
    if !other_frames.is_empty() {
        let mut v: Vec<&str> = other_frames.into_iter().collect();
        v.sort_unstable();
        notes.push(format!(
            "scans on {} come from several frames ({laser_frame}, {}); all were kept and the offset of {laser_frame} is used",
            scan_name,
            v.join(", ")
        ));
    }
    let scan_seqs: Vec<Option<u32>> = raw_scans.iter().map(|m| m.seq).collect();
    let mut scans: Vec<LaserScan> = raw_scans.into_iter().map(|m| m.scan).collect();

    // tf links, child → parent. /tf_static wins over /tf for the same child.
    let mut links: HashMap<String, Link> = HashMap::new();
    let mut conflicts: HashSet<String> = HashSet::new();
    for t in &col.topics {
        if t.kind != Some(Kind::Tf) {
            continue;
        }
        let bare = t.name.trim_start_matches('/');
        let is_static = match bare {
            "tf_static" => true,
            "tf" => false,
            _ => continue,
        };
        let t = col.checked(path, col.by_name[&t.name])?;
        for m in &t.tfs {
            let e = links.entry(m.child.clone()).or_insert_with(|| Link {
                parent: m.parent.clone(),
                samples: Vec::new(),
                is_static,
            });
            if e.is_static && !is_static {
                continue;
            }
            if is_static && !e.is_static {
                *e = Link {
                    parent: m.parent.clone(),
                    samples: Vec::new(),
                    is_static,
                };
            }
            if e.parent != m.parent {
                // A frame with two parents is not a tree; keep the first parent seen.
                conflicts.insert(m.child.clone());
                continue;
            }
            e.samples.push((m.stamp, m.pose));
        }
    }
    if !conflicts.is_empty() {
        let mut v: Vec<String> = conflicts.into_iter().collect();
        v.sort_unstable();
        notes.push(format!(
            "tf frames with more than one parent ({}): only the first parent seen is used",
            v.join(", ")
        ));
    }
    for l in links.values_mut() {
        l.samples.sort_by(|a, b| a.0.total_cmp(&b.0));
    }

    let mut odom_source = String::new();
    // The odometry samples' ROS1 header.seq, when they come from an Odometry topic.
    let mut odom_seqs: Option<Vec<Option<u32>>> = None;
    let (mut odometry, base_frame): (Vec<Odometry>, Option<String>) = match odom_i {
        Some(i) => {
            let t = col.checked(path, i)?;
            odom_source = match t.odoms.first() {
                Some(o) => format!("{} ({}→{})", t.name, o.frame_id, o.child_frame_id),
                None => t.name.clone(),
            };
            let base = t
                .odoms
                .first()
                .map(|o| o.child_frame_id.clone())
                .filter(|s| !s.is_empty());
            odom_seqs = Some(t.odoms.iter().map(|o| o.seq).collect());
            (
                t.odoms
                    .iter()
                    .map(|o| Odometry {
                        stamp: o.stamp,
                        pose: o.pose,
                        speed: o.speed.is_finite().then_some(o.speed),
                    })
                    .collect(),
                base,
            )
        }
        None => match odom_link_from_tf(&links, &laser_frame) {
            Some((base, link)) => {
                odom_source = format!("/tf {}→{}", link.parent, base);
                notes.push(format!(
                    "no nav_msgs/Odometry topic: odometry taken from /tf transforms {}→{base}",
                    link.parent
                ));
                (
                    link.samples
                        .iter()
                        .map(|&(stamp, pose)| Odometry {
                            stamp,
                            pose,
                            speed: None,
                        })
                        .collect(),
                    Some(base),
                )
            }
            None => {
                notes.push("no nav_msgs/Odometry topic and no odom→base transform in /tf: the log has no odometry".into());
                (Vec::new(), None)
            }
        },
    };
    // The recording order (ROS1 header.seq) of every scan and odometry sample, or why it is
    // unknown.
    // Named by the messages, not the container: every ROS 2 storage gives the same notes.
    let messages = if format.starts_with("ROS1") {
        format
    } else {
        "ROS 2"
    };
    let ranks = recording_ranks(
        &scan_seqs,
        odom_seqs.as_deref(),
        odometry.is_empty(),
        messages,
    );
    let late = ranks
        .as_ref()
        .ok()
        .map(|(scan_ranks, _)| crate::log::late_in_recording_order(scan_ranks, &scans));
    let apply = match (opts.acquisition_order, &ranks) {
        (Detect::Off, _) => false,
        (Detect::On, Err(why)) => {
            return Err(IoError::format(path, format!("acquisition order: {why}")));
        }
        (Detect::On, Ok(_)) => true,
        (Detect::Auto, Err(_)) => false,
        (Detect::Auto, Ok(_)) => late.is_some_and(|n| n > 0),
    };
    detections.push(crate::log::acquisition_order_detection(
        opts.acquisition_order,
        apply,
        late,
        scans.len(),
        ranks.as_ref().err().map(String::as_str),
    ));
    match ranks {
        Ok((scan_ranks, odom_ranks)) if apply => {
            let (s, o, note) = crate::log::in_acquisition_order(
                scan_ranks
                    .into_iter()
                    .zip(std::mem::take(&mut scans))
                    .collect(),
                odom_ranks
                    .into_iter()
                    .zip(std::mem::take(&mut odometry))
                    .collect(),
            );
            (scans, odometry) = (s, o);
            notes.push(note);
        }
        _ => {
            // Stable: equal stamps keep container order.
            scans.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
            odometry.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
        }
    }

    let laser_offset = match &base_frame {
        Some(base) => match chain_pose(&links, &laser_frame, base) {
            Some(p) => p,
            None => {
                notes.push(format!(
                    "no transform from base frame '{base}' to laser frame '{laser_frame}' in /tf_static or /tf: laser_offset = identity"
                ));
                Pose2::IDENTITY
            }
        },
        None => {
            notes.push(format!(
                "base frame unknown (no odometry): laser_offset = identity for laser frame '{laser_frame}'"
            ));
            Pose2::IDENTITY
        }
    };

    let mut source = format!("{format} {} (scans {scan_name}", path.display());
    if !odom_source.is_empty() {
        source.push_str(&format!(", odometry {odom_source}"));
    }
    source.push(')');
    // `read_log` truncates to `max_scans` after the detections, which read the whole log.
    Ok(Log {
        source,
        scans,
        odometry,
        laser_offset,
        notes,
        detections,
        recorded_poses: Vec::new(),
    })
}

/// The recording rank of every scan and odometry sample (ROS1 `header.seq`), or why the
/// recording order is unknown: a format without sequence numbers, or numbers repeated by
/// several publishers or a restarted driver.
fn recording_ranks(
    scan_seqs: &[Option<u32>],
    odom_seqs: Option<&[Option<u32>]>,
    no_odometry: bool,
    format: &str,
) -> Result<(Vec<u64>, Vec<u64>), String> {
    let ranks = |what: &str, seqs: &[Option<u32>]| -> Result<Vec<u64>, String> {
        let ranks: Vec<u64> = seqs
            .iter()
            .map(|q| q.map(u64::from))
            .collect::<Option<_>>()
            .ok_or_else(|| {
                format!("it needs the recording order of the {what} (ROS1 header.seq); {format} {what} have none")
            })?;
        let mut sorted = ranks.clone();
        sorted.sort_unstable();
        let n = sorted.windows(2).filter(|w| w[0] == w[1]).count();
        if n > 0 {
            return Err(format!(
                "it needs the recording order of the {what}, but {n} of them repeat another's header.seq (several publishers, or a restarted driver?)"
            ));
        }
        Ok(ranks)
    };
    let scan_ranks = ranks("scans", scan_seqs)?;
    let odom_ranks = match odom_seqs {
        Some(q) => ranks("odometry messages", q)?,
        None if no_odometry => Vec::new(),
        None => {
            return Err(format!(
                "it needs the recording order of the odometry (ROS1 header.seq); {format} odometry transforms (/tf) have none"
            ));
        }
    };
    Ok((scan_ranks, odom_ranks))
}

/// Walks up the tf tree from the laser frame to the first link that moves (or whose parent is
/// named like an odometry frame): that link is odom→base, its child the base frame.
fn odom_link_from_tf<'a>(
    links: &'a HashMap<String, Link>,
    laser: &str,
) -> Option<(String, &'a Link)> {
    let mut frame = laser.to_string();
    let mut seen = HashSet::new();
    while seen.insert(frame.clone()) {
        let link = links.get(&frame)?;
        if !link.is_static && (link.varies() || link.parent.contains("odom")) {
            return Some((frame, link));
        }
        frame = link.parent.clone();
    }
    None
}

/// Pose of `child` in `ancestor`, composed along fixed links (static ones, or the first sample
/// of a /tf link). `None` if `ancestor` is not above `child`.
fn chain_pose(links: &HashMap<String, Link>, child: &str, ancestor: &str) -> Option<Pose2> {
    let mut acc = Pose2::IDENTITY;
    let mut frame = child.to_string();
    let mut seen = HashSet::new();
    while frame != ancestor {
        if !seen.insert(frame.clone()) {
            return None;
        }
        let link = links.get(&frame)?;
        let (_, p) = link.samples.first()?;
        acc = p.compose(&acc);
        frame = link.parent.clone();
    }
    Some(acc)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Without the Odometry topic, the odom→base_link transforms of /tf give the same
    /// odometry (the benchmark bags publish both) and the same laser offset.
    #[test]
    fn odometry_from_tf_matches_odom_topic() {
        let p = slam_core::datasets::require_dataset("bags/benchmark/fr079.orig.bag");
        let bytes = std::fs::read(&p).unwrap();
        let (col, notes) = crate::ros1::walk(&p, &bytes).unwrap();
        let mut without_odom = col.clone();
        let with_odom =
            assemble(&p, "ROS1 bag", col, &ReadOptions::default(), notes.clone()).unwrap();
        without_odom.remove_topic("/odom");
        let col = without_odom;
        let from_tf = assemble(&p, "ROS1 bag", col, &ReadOptions::default(), notes).unwrap();
        assert_eq!(from_tf.odometry.len(), with_odom.odometry.len());
        for (a, b) in from_tf.odometry.iter().zip(&with_odom.odometry) {
            assert_eq!(a.stamp, b.stamp);
            assert!((a.pose.x - b.pose.x).abs() < 1e-9 && (a.pose.y - b.pose.y).abs() < 1e-9);
            assert!(slam_core::normalize_angle(a.pose.theta - b.pose.theta).abs() < 1e-9);
        }
        assert_eq!(from_tf.laser_offset, with_odom.laser_offset);
        assert!((from_tf.laser_offset.x - 0.04).abs() < 1e-12);
        assert!(
            from_tf
                .notes
                .iter()
                .any(|n| n.contains("odometry taken from /tf")),
            "{:?}",
            from_tf.notes
        );
    }

    #[test]
    fn acquisition_order_refuses_an_unknown_recording_order() {
        let p = slam_core::datasets::require_dataset("bags/benchmark/fr079.orig.bag");
        let bytes = std::fs::read(&p).unwrap();
        // /tf odometry carries no recording order: acquisition order refuses it clearly.
        let (mut col, notes) = crate::ros1::walk(&p, &bytes).unwrap();
        col.remove_topic("/odom");
        let ordered = ReadOptions {
            acquisition_order: Detect::On,
            ..Default::default()
        };
        let err = assemble(&p, "ROS1 bag", col, &ordered, notes)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("odometry transforms (/tf)") && err.contains("header.seq"),
            "{err}"
        );
        // Two scans with one seq number: the recording order is unknown, so refused.
        let (mut col, notes) = crate::ros1::walk(&p, &bytes).unwrap();
        let scans = &mut col.topics[col.by_name["/scan"]].scans;
        scans[5].seq = scans[4].seq;
        let err = assemble(&p, "ROS1 bag", col.clone(), &ordered, notes.clone())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("1 of them repeat another's header.seq"),
            "{err}"
        );
        // Detected (the default), the unknown order is reported and the log read by stamp.
        let log = assemble(&p, "ROS1 bag", col, &ReadOptions::default(), notes).unwrap();
        let d = &log.detections[0];
        assert!(
            !d.applied && d.evidence.contains("repeat another's header.seq"),
            "{d:?}"
        );
    }

    fn tf(stamp: f64, parent: &str, child: &str, x: f64) -> TfMsg {
        TfMsg {
            stamp,
            parent: parent.into(),
            child: child.into(),
            pose: Pose2::new(x, 0.0, 0.0),
        }
    }

    #[test]
    fn chain_through_intermediate_frames() {
        // odom → base_footprint (moving) → base_link (fixed, on /tf) → laser (static).
        let mut links = HashMap::new();
        links.insert(
            "laser".to_string(),
            Link {
                parent: "base_link".into(),
                samples: vec![(0.0, Pose2::new(0.1, 0.0, 0.0))],
                is_static: true,
            },
        );
        let fixed = [
            tf(0.0, "base_footprint", "base_link", 0.2),
            tf(1.0, "base_footprint", "base_link", 0.2),
        ];
        links.insert(
            "base_link".to_string(),
            Link {
                parent: "base_footprint".into(),
                samples: fixed.iter().map(|t| (t.stamp, t.pose)).collect(),
                is_static: false,
            },
        );
        let moving = [
            tf(0.0, "odom", "base_footprint", 0.0),
            tf(1.0, "odom", "base_footprint", 1.0),
        ];
        links.insert(
            "base_footprint".to_string(),
            Link {
                parent: "odom".into(),
                samples: moving.iter().map(|t| (t.stamp, t.pose)).collect(),
                is_static: false,
            },
        );
        let (base, link) = odom_link_from_tf(&links, "laser").unwrap();
        assert_eq!(base, "base_footprint");
        assert_eq!(link.samples.len(), 2);
        let off = chain_pose(&links, "laser", &base).unwrap();
        assert!((off.x - 0.3).abs() < 1e-12);
        assert!(chain_pose(&links, "laser", "map").is_none());
    }
}
