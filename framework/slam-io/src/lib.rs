/*!
Log readers and result writers.

Every reader turns its input into one in-memory [`Log`]: laser scans as recorded, odometry
poses, and the laser's mounting offset on the robot base. Readers never interpret ranges: the
engine decides which beams are hits, no-returns or invalid.

[`read_log`] detects the format by content (ROS1 bag magic, MCAP magic, gzip magic) or by
shape (a rosbag2 directory, CARMEN text) and dispatches to:
* ROS1 bags v2.0: `sensor_msgs/LaserScan`, `nav_msgs/Odometry`,
  `tf2_msgs/TFMessage`, with a tolerant container walk that rebuilds broken indexes;
* ROS2 MCAP files, rosbag2 sqlite3 files (`.db3`) and rosbag2 directories of either storage
  (CDR messages);
* CARMEN logs, plain or gzip'd (see [`carmen`] for the conventions on angles, `range_max`,
  odometry and laser offset).

Writers: [`atomic_write`], TUM trajectories ([`write_tum`], [`read_tum`]) and maps
([`write_map_server`], [`write_map_png`]).

Bags and MCAP files cut off by a crash (or an incomplete copy) are read up to their last
intact message, with a note saying where the file ends and how much was read; one cut before
its first message is an error.

Every error is an [`IoError`] that displays as one line naming the file (and the line for
text formats). Malformed input never panics.
*/
mod atomic;
pub mod carmen;
pub mod convert;
pub mod detect;
mod error;
pub mod inspect;
mod log;
mod map;
mod ros;
mod ros1;
mod ros2;
mod rosmsg;
pub mod scan_delay;
mod tum;

pub use atomic::{atomic_write, atomic_write_with};
pub use convert::{Compression, Converted, convert};
pub use detect::{BeamAngles, Detect, Detection};
pub use error::IoError;
pub use log::{LaserScan, Log, Odometry, acquisition_times};
pub use map::{
    MapMode, OccupancyImage, as_read_from_scale, read_map_server, write_map_png, write_map_server,
    write_map_server_mode,
};
pub use rosmsg::yaw_from_quaternion;
pub use tum::{read_tum, write_tum};

/// FLASER conventions and the CARMEN reader; re-exported here for discoverability.
pub use carmen::FLASER_DEFAULT_RANGE_MAX;

use std::io::Read;
use std::path::Path;

/// What to read from a log. With no topics given, each is detected by message type and must
/// be unambiguous.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReadOptions {
    /// ROS: the `sensor_msgs/LaserScan` topic. CARMEN: the laser message type
    /// (`FLASER`, `ROBOTLASER1` or `RAWLASER1`).
    pub scan_topic: Option<String>,
    /// ROS: the `nav_msgs/Odometry` topic (without one, odometry comes from the odom→base
    /// transform in `/tf`). CARMEN: `ODOM`, or the laser message type to use its pose.
    pub odom_topic: Option<String>,
    /// Keep only the first `n` scans (by stamp), and odometry up to the last kept scan plus
    /// one more sample (so the last scan can still be interpolated).
    pub max_scans: Option<usize>,
    /// Keep only the scans stamped within this window, in seconds after the log's first scan
    /// (half-open: `start <= t - t0 < end`), applied before `max_scans`; odometry is kept
    /// from the sample before the first kept scan to the one after the last. For runs on a
    /// part of a log (map on the first half, localize on the second).
    pub time_window: Option<TimeWindow>,
    /// Reverse the odometry increments during which the reported speed says the robot drove
    /// backwards while the pose moved forward ([`Log::direction_from_twist`]; FR079). `Auto`:
    /// when most such increments move forward ([`detect::twist_detection`]).
    pub direction_from_twist: Detect,
    /// Process scans and odometry in the order they were recorded (ROS1 `header.seq`, CARMEN
    /// file order) at times estimated from their stamps read as delivery times
    /// ([`acquisition_times`]), instead of sorted by stamp; outputs keep the scans' stamps.
    /// Intel's stamps are IPC delivery times, 631 scans stamped after the next scan recorded.
    /// `Auto`: when the recording order is known and some scan is stamped later than the scan
    /// recorded after it.
    pub acquisition_order: Detect,
    /// `Carmen` places 180- and 360-beam scans 1° (0.5°) apart from −90°, as CARMEN's front
    /// laser records them ([`Log::carmen_beam_angles`]), instead of the angles the log
    /// declares. `Auto`: when every such scan declares a converter's π/(n − 1) spread
    /// ([`detect::beam_angle_detection`]).
    pub beam_angles: BeamAngles,
    /// Seconds each scan was taken before its stamp: odometry and time steps are read that
    /// much earlier ([`LaserScan::acquired`]); outputs keep the stamps. `None` (the default):
    /// estimated from the log ([`detect::scan_delay_detection`]); `Some(0.0)` turns it off.
    pub scan_delay: Option<f64>,
    /// Ignore the scan stamps: scans in file order, with the odometry their own laser lines
    /// carry, on a clock synthesized from it (CARMEN `FLASER`/`ROBOTLASER1`). `Auto`: when
    /// more than 10 % of consecutive scans repeat the stamp before them (corrected logs that print
    /// every stamp as 0). Other formats' stamps are always used.
    pub ignore_stamps: Detect,
}

/// A window of a log's time, seconds after its first scan's stamp: `start..end`, half-open.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeWindow {
    pub start: f64,
    pub end: f64,
}

impl std::str::FromStr for TimeWindow {
    type Err = String;
    /// `START..END`, either side may be empty (`..600`, `600..`).
    fn from_str(s: &str) -> Result<TimeWindow, String> {
        let (a, b) = s.split_once("..").ok_or_else(|| {
            format!("time window `{s}`: expected START..END in seconds, e.g. 0..1345.5")
        })?;
        let side = |t: &str, empty: f64| -> Result<f64, String> {
            let t = t.trim();
            if t.is_empty() {
                return Ok(empty);
            }
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    format!("time window `{s}`: `{t}` is not a finite number of seconds")
                })
        };
        let w = TimeWindow {
            start: side(a, 0.0)?,
            end: side(b, f64::INFINITY)?,
        };
        if w.start < 0.0 || w.end <= w.start {
            return Err(format!(
                "time window `{s}`: needs 0 <= START < END (seconds after the first scan)"
            ));
        }
        Ok(w)
    }
}

impl ReadOptions {
    /// No correction at all: sorted by stamp, odometry and beam angles as declared, no scan
    /// delay (what the log holds, for readers' tests and for comparisons with the detections).
    pub fn as_recorded() -> ReadOptions {
        ReadOptions {
            direction_from_twist: Detect::Off,
            acquisition_order: Detect::Off,
            beam_angles: BeamAngles::Declared,
            scan_delay: Some(0.0),
            ignore_stamps: Detect::Off,
            ..Default::default()
        }
    }
}

/// The formats [`read_log`] understands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogFormat {
    Ros1Bag,
    Mcap,
    /// A rosbag2 sqlite3 storage file (`.db3`).
    Rosbag2Db3,
    Rosbag2Dir,
    Carmen,
    CarmenGz,
}

const GZIP_MAGIC: &[u8] = &[0x1f, 0x8b];

/// Reads a log of any supported format, with the input quirks it shows corrected
/// ([`prepare`]).
pub fn read_log(path: &Path, opts: &ReadOptions) -> Result<Log, IoError> {
    let mut log = read_raw(path, opts)?;
    prepare(&mut log, opts)?;
    Ok(log)
}

/// Reads a log as its format gives it: topics selected, in stamp order or (detected or asked
/// for) in acquisition order, which needs the format's recording order. No other correction,
/// and not truncated: what [`prepare`] then works on (fault injection goes in between).
pub fn read_raw(path: &Path, opts: &ReadOptions) -> Result<Log, IoError> {
    read_format(path, opts).map(|(log, _)| log)
}

/// One message stream of a log: a ROS topic, or a CARMEN message type.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Stream {
    /// Topic name (ROS), or the message keyword (CARMEN: `FLASER`, `ODOM`, …).
    pub name: String,
    /// Message type (ROS: e.g. `sensor_msgs/LaserScan`; CARMEN: "CARMEN text").
    pub type_name: String,
    pub messages: usize,
}

/// [`read_raw`], and every message stream the log holds (read or not), for `slam inspect`.
pub fn read_raw_with_streams(
    path: &Path,
    opts: &ReadOptions,
) -> Result<(Log, Vec<Stream>), IoError> {
    read_format(path, opts)
}

/// Message counts per CARMEN keyword (the first word of every message line), in the order
/// first seen.
fn carmen_streams(text: &[u8]) -> Vec<Stream> {
    let mut streams: Vec<Stream> = Vec::new();
    for line in text.split(|&b| b == b'\n') {
        let line = line.trim_ascii();
        if line.is_empty() || line[0] == b'#' {
            continue;
        }
        let word = line
            .split(|b| b.is_ascii_whitespace())
            .next()
            .unwrap_or_default();
        match streams.iter_mut().find(|s| s.name.as_bytes() == word) {
            Some(s) => s.messages += 1,
            None => streams.push(Stream {
                name: String::from_utf8_lossy(word).into_owned(),
                type_name: "CARMEN text".into(),
                messages: 1,
            }),
        }
    }
    streams
}

/// The corrections every log gets, each recorded as a [`Detection`] and noted: CARMEN beam
/// angles, the odometry direction, the laser-to-odometry stamp delay; then `max_scans`. The
/// detections read the whole log. A non-finite `scan_delay` is refused.
pub fn prepare(log: &mut Log, opts: &ReadOptions) -> Result<(), IoError> {
    if let Some(d) = opts.scan_delay
        && !d.is_finite()
    {
        return Err(IoError::format(
            std::path::Path::new(&log.source),
            format!("scan delay {d}: not a finite number of seconds"),
        ));
    }
    let beams = detect::beam_angle_detection(log, opts.beam_angles);
    if beams.applied {
        let n = log.carmen_beam_angles();
        log.notes.push(format!(
            "CARMEN beam angles: {n} of {} scans placed 1° (0.5° for 360 beams) apart from −90°",
            log.scans.len()
        ));
    }
    log.detections.push(beams);
    let twist = detect::twist_detection(log, opts.direction_from_twist);
    if twist.applied {
        let n = log.direction_from_twist();
        log.notes.push(format!(
            "odometry direction from twist: {n} of {} increments reversed (the speed says the robot drove backwards)",
            log.odometry.len().saturating_sub(1),
        ));
    }
    log.detections.push(twist);
    let synthesized = log
        .detections
        .iter()
        .any(|d| d.quirk == "ignore_stamps" && d.applied);
    let (delay, seconds) = if synthesized && opts.scan_delay.is_none() {
        (
            detect::scan_delay_not_estimated(
                "the stamps are ignored: the scans and their odometry come from the same lines",
            ),
            0.0,
        )
    } else {
        detect::scan_delay_detection(log, opts.scan_delay)
    };
    if delay.applied {
        for s in &mut log.scans {
            s.acquired -= seconds;
        }
        log.notes.push(format!(
            "scan delay {seconds} s: odometry and time steps read {seconds} s before each scan's stamp"
        ));
    }
    log.detections.push(delay);
    // Detections first, so the user reads what was decided before what followed from it.
    let decided: Vec<String> = log.detections.iter().map(Detection::note).collect();
    log.notes.splice(0..0, decided);
    if let Some(note) = sparse_scans_note(log) {
        log.notes.push(note);
    }
    if let Some(w) = opts.time_window {
        window(log, w);
    }
    truncate(log, opts.max_scans);
    Ok(())
}

fn read_format(path: &Path, opts: &ReadOptions) -> Result<(Log, Vec<Stream>), IoError> {
    match open(path)? {
        Opened::Ros(c) => {
            let walked = ros::walk(path, &c, ros::Collector::default())?;
            // The container's bytes are not needed to assemble the log.
            drop(c);
            walked.assemble(path, opts)
        }
        Opened::Carmen(bytes) => Ok((carmen::read(path, &bytes, opts)?, carmen_streams(&bytes))),
        Opened::CarmenGz(bytes) => {
            let mut text = Vec::new();
            flate2::read::MultiGzDecoder::new(bytes.as_slice())
                .read_to_end(&mut text)
                .map_err(|e| {
                    IoError::format(path, format!("gzip data is corrupt or truncated: {e}"))
                })?;
            if text.is_empty() {
                return Err(IoError::format(path, "empty file (gzip holds no data)"));
            }
            Ok((carmen::read(path, &text, opts)?, carmen_streams(&text)))
        }
    }
}

/// A log as its format is detected: a ROS container for [`ros::walk`], or a CARMEN file's
/// bytes (gzip'd or not).
pub(crate) enum Opened {
    Ros(ros::Container),
    Carmen(Vec<u8>),
    CarmenGz(Vec<u8>),
}

/// Detects the format of the log at `path` and reads what its reader needs: a file whole, but
/// a directory's storage files and a sqlite3 file are left to their reader. Shared by the
/// readers and `slam convert`.
pub(crate) fn open(path: &Path) -> Result<Opened, IoError> {
    if path.is_dir() {
        return match detect_dir(path) {
            Some(LogFormat::Rosbag2Dir) => Ok(Opened::Ros(ros::Container::Dir)),
            _ => Err(IoError::format(path, NOT_ROSBAG2)),
        };
    }
    // SQLite reads its file itself: only its head is read here.
    if detect_format(path)? == LogFormat::Rosbag2Db3 {
        return Ok(Opened::Ros(ros::Container::Db3));
    }
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, &e))?;
    Ok(match detect_bytes(path, &bytes)? {
        LogFormat::Ros1Bag => Opened::Ros(ros::Container::Ros1Bag(bytes)),
        LogFormat::Mcap => Opened::Ros(ros::Container::Mcap(bytes)),
        LogFormat::Carmen => Opened::Carmen(bytes),
        LogFormat::CarmenGz => Opened::CarmenGz(bytes),
        // Only directories are rosbag2 bags; detect_bytes never says so for a file.
        LogFormat::Rosbag2Dir => Opened::Ros(ros::Container::Dir),
        LogFormat::Rosbag2Db3 => Opened::Ros(ros::Container::Db3),
    })
}

/// The format [`read_log`] would read `path` as, from its first 64 KiB (or, for a directory,
/// its listing).
pub fn detect_format(path: &Path) -> Result<LogFormat, IoError> {
    if path.is_dir() {
        return detect_dir(path).ok_or_else(|| IoError::format(path, NOT_ROSBAG2));
    }
    let f = std::fs::File::open(path).map_err(|e| IoError::io(path, &e))?;
    let mut head = Vec::new();
    f.take(1 << 16)
        .read_to_end(&mut head)
        .map_err(|e| IoError::io(path, &e))?;
    detect_bytes(path, &head)
}

const NOT_ROSBAG2: &str =
    "directory is not a rosbag2 bag (expected metadata.yaml and *.mcap or *.db3 files)";

/// A directory with `metadata.yaml` is a rosbag2 bag; the reader explains what is wrong with
/// its storage files, if anything.
fn detect_dir(dir: &Path) -> Option<LogFormat> {
    dir.join("metadata.yaml")
        .is_file()
        .then_some(LogFormat::Rosbag2Dir)
}

/// Detects the format of a file's content; the extension only decides for text.
fn detect_bytes(path: &Path, bytes: &[u8]) -> Result<LogFormat, IoError> {
    if bytes.is_empty() {
        return Err(IoError::format(path, "empty file"));
    }
    if bytes.starts_with(ros1::MAGIC) {
        return Ok(LogFormat::Ros1Bag);
    }
    if bytes.starts_with(b"#ROSBAG V") {
        let v = bytes.split(|&b| b == b'\n').next().unwrap_or_default();
        return Err(IoError::format(
            path,
            format!(
                "unsupported ROS bag version '{}' (only V2.0 is read)",
                String::from_utf8_lossy(v)
            ),
        ));
    }
    if bytes.starts_with(ros2::MAGIC) {
        return Ok(LogFormat::Mcap);
    }
    if bytes.starts_with(ros2::SQLITE_MAGIC) {
        return Ok(LogFormat::Rosbag2Db3);
    }
    if bytes.starts_with(GZIP_MAGIC) {
        return Ok(LogFormat::CarmenGz);
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ext == "db3" {
        // Not an SQLite header: let SQLite say what is wrong with the file.
        return Ok(LogFormat::Rosbag2Db3);
    }
    if matches!(ext.as_str(), "log" | "clf" | "carmen") || looks_like_carmen(bytes) {
        return Ok(LogFormat::Carmen);
    }
    Err(IoError::format(
        path,
        "unrecognised log format (expected a ROS1 bag, an MCAP file, a rosbag2 sqlite3 file, a rosbag2 directory or a CARMEN log)",
    ))
}

/// Text whose first message line starts with a CARMEN message name.
fn looks_like_carmen(bytes: &[u8]) -> bool {
    let head = &bytes[..bytes.len().min(1 << 16)];
    head.split(|&b| b == b'\n')
        .map(|l| l.trim_ascii())
        .find(|l| !l.is_empty() && l[0] != b'#')
        .and_then(|l| l.split(|b| b.is_ascii_whitespace()).next())
        .is_some_and(|w| {
            matches!(
                w,
                b"ODOM"
                    | b"FLASER"
                    | b"RLASER"
                    | b"ROBOTLASER1"
                    | b"RAWLASER1"
                    | b"PARAM"
                    | b"SYNC"
                    | b"NEFF"
            )
        })
}

/// Median odometry motion between consecutive scans above which a log's scans count as far
/// apart (m, rad): the default pipelines' local matchers expect scans a few centimetres and
/// degrees apart, as the benchmark logs' 5–40 Hz lasers give them (ACES: 0.01 m, 0.01 rad).
pub const SPARSE_SCAN_TRAVEL: f64 = 0.5;
pub const SPARSE_SCAN_ROTATION: f64 = 0.25;

/// A note when the scans are far apart by the odometry (subsampled logs such as the corrected
/// CARMEN logs, 0.5–1 m apart): nothing is corrected, but the user should know that the
/// matchers then work far outside what they were made for (docs/evaluation.md).
fn sparse_scans_note(log: &Log) -> Option<String> {
    let odometry = &log.odometry;
    if log.scans.len() < 10 || odometry.is_empty() {
        return None;
    }
    let nearest = |t: f64| {
        let i = odometry
            .partition_point(|o| o.stamp < t)
            .min(odometry.len() - 1);
        let j = i.saturating_sub(1);
        if (odometry[j].stamp - t).abs() < (odometry[i].stamp - t).abs() {
            odometry[j].pose
        } else {
            odometry[i].pose
        }
    };
    let poses: Vec<slam_core::Pose2> = log.scans.iter().map(|s| nearest(s.acquired)).collect();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let steps: Vec<slam_core::Pose2> = poses.windows(2).map(|w| w[0].between(&w[1])).collect();
    let travel = median(steps.iter().map(|d| d.norm()).collect());
    let rotation = median(steps.iter().map(|d| d.theta.abs()).collect());
    (travel > SPARSE_SCAN_TRAVEL || rotation > SPARSE_SCAN_ROTATION).then(|| {
        format!(
            "the scans are far apart: median {travel:.2} m and {rotation:.2} rad of odometry between consecutive scans; the pipelines' local matchers expect a few centimetres and degrees (a subsampled log?), so expect them to drift (docs/evaluation.md)"
        )
    })
}

/// Applies [`ReadOptions::time_window`] to a sorted log: by the scans' stamps (what outputs
/// and relations use), odometry from the sample at or before the first kept scan's
/// acquisition to the one after the last's, so both ends can still be interpolated.
fn window(log: &mut Log, w: TimeWindow) {
    let Some(t0) = log.scans.iter().map(|s| s.stamp).reduce(f64::min) else {
        return;
    };
    let before = log.scans.len();
    log.scans
        .retain(|s| s.stamp - t0 >= w.start && s.stamp - t0 < w.end);
    match (
        log.scans.iter().map(|s| s.acquired).reduce(f64::min),
        log.scans.iter().map(|s| s.acquired).reduce(f64::max),
    ) {
        (Some(first), Some(last)) => keep_odometry_around(log, Some(first), last),
        _ => log.odometry.clear(),
    }
    log.notes.push(format!(
        "time window {}..{} s after the first scan: {} of {before} scans kept",
        w.start,
        w.end,
        log.scans.len()
    ));
}

/// Keeps the odometry from the sample at or before `first` (from the start without one) to
/// the sample after `last`, so that scans acquired at both ends can still be interpolated.
fn keep_odometry_around(log: &mut Log, first: Option<f64>, last: f64) {
    let upto = (log.odometry.partition_point(|o| o.stamp <= last) + 1).min(log.odometry.len());
    log.odometry.truncate(upto);
    if let Some(first) = first {
        let from = log
            .odometry
            .partition_point(|o| o.stamp <= first)
            .saturating_sub(1);
        log.odometry.drain(..from);
    }
}

/// Applies [`ReadOptions::max_scans`] to a sorted log.
fn truncate(log: &mut Log, max_scans: Option<usize>) {
    let Some(n) = max_scans else { return };
    if log.scans.len() <= n {
        return;
    }
    log.scans.truncate(n);
    match log.scans.last().map(|s| s.acquired) {
        Some(last) => keep_odometry_around(log, None, last),
        None => log.odometry.clear(),
    }
    log.notes
        .push(format!("truncated to the first {n} scans (max_scans)"));
}
