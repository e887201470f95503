//! CARMEN log reader (plain text or gzip).
//!
//! Understood lines: `ODOM`, `FLASER`, `ROBOTLASER1`, `RAWLASER1` and `PARAM`; `SYNC`, `NEFF`
//! and `#` comments are skipped, other message types are skipped and counted in a note. Every
//! message ends with `ipc_timestamp ipc_hostname logger_timestamp`; the `ipc_timestamp` is the
//! stamp (the benchmark relations use it).
//!
//! Conventions, chosen so that a CARMEN log and the benchmark bag converted from it give
//! identical scans:
//! * `FLASER` carries no angle metadata: beam `i` of `n` is at `−π/2 + i·π/(n−1)`, the
//!   convention of the converter that produced the benchmark bags (GMapping instead assumes
//!   1° or 0.5° steps symmetric about the forward axis; the two differ by about 0.5°).
//! * `FLASER` `range_max` is 80 m unless a `PARAM robot_front_laser_max <m>` line precedes
//!   the scan. `range_min` is 0 for every CARMEN laser message (the format has none).
//! * Laser offset: `ROBOTLASER1` gives it as `robot⁻¹·laser`; `FLASER`/`RAWLASER1` give
//!   nothing usable, so it is the identity (with a note).
//! * Odometry: the `ODOM` lines; without any, the odometry triple of `FLASER` or the robot
//!   pose of `ROBOTLASER1`.
//! * Stamps that cannot order the scans (more than 10 % of consecutive scans repeating the
//!   stamp before them, as in corrected logs that print every stamp as 0) are ignored by default: scans keep file
//!   order, with the odometry their own lines carry, on a clock synthesized from that
//!   odometry ([`synthesized_interval`]).
//! * The robot poses of `FLASER`/`ROBOTLASER1` are kept as [`Log::recorded_poses`] (a
//!   corrected log's reference trajectory).
//! * Ranges are kept as written. `nan`/`inf` tokens are errors: the format gives them no
//!   meaning, so they mean the file is damaged.

use crate::{Detect, Detection, IoError, LaserScan, Log, Odometry, ReadOptions};
use slam_core::{Pose2, StampedPose};
use std::collections::BTreeMap;
use std::f64::consts::{FRAC_PI_2, PI};
use std::path::Path;

/// FLASER's `range_max` when no PARAM says otherwise (SICK LMS in the benchmark logs).
pub const FLASER_DEFAULT_RANGE_MAX: f32 = 80.0;

const LASER_TYPES: [&str; 3] = ["FLASER", "ROBOTLASER1", "RAWLASER1"];

struct LaserLine {
    scan: LaserScan,
    /// Pose usable as odometry when there are no ODOM lines.
    odom: Option<Pose2>,
    /// The robot pose the line records (FLASER's first triple, ROBOTLASER1's robot pose): in
    /// a corrected log, the corrected pose.
    robot: Option<Pose2>,
    /// Laser pose in the robot frame (ROBOTLASER1 only).
    offset: Option<Pose2>,
}

/// Tokens of one line with its number, for error messages.
struct Line<'a> {
    path: &'a Path,
    no: usize,
    tok: Vec<&'a str>,
}

impl Line<'_> {
    fn err(&self, msg: impl Into<String>) -> IoError {
        IoError::line(self.path, self.no, msg)
    }

    fn get(&self, i: usize, what: &str) -> Result<&str, IoError> {
        self.tok.get(i).copied().ok_or_else(|| {
            self.err(format!(
                "{} has {} fields, too few for {what}",
                self.tok[0],
                self.tok.len() - 1
            ))
        })
    }

    fn f64(&self, i: usize, what: &str) -> Result<f64, IoError> {
        let t = self.get(i, what)?;
        match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(self.err(format!(
                "{} {what} is '{t}': non-finite values have no meaning in CARMEN logs",
                self.tok[0]
            ))),
            Err(_) => Err(self.err(format!("{} {what} '{t}' is not a number", self.tok[0]))),
        }
    }

    /// Ranges are parsed straight to f32 so a value printed from an f32 round-trips exactly.
    fn ranges(&self, start: usize, n: usize) -> Result<Vec<f32>, IoError> {
        (start..start + n)
            .map(|i| {
                let t = self.get(i, "the readings")?;
                match t.parse::<f32>() {
                    Ok(v) if v.is_finite() => Ok(v),
                    // A finite number too large for a range (f32) is not "non-finite".
                    Ok(_) if t.parse::<f64>().is_ok_and(f64::is_finite) => Err(self.err(format!(
                        "{} reading {} is '{t}': beyond any range a laser can report (more than {:e} m)",
                        self.tok[0],
                        i - start + 1,
                        f32::MAX
                    ))),
                    Ok(_) => Err(self.err(format!(
                        "{} reading {} is '{t}': non-finite ranges have no meaning in CARMEN logs",
                        self.tok[0],
                        i - start + 1
                    ))),
                    Err(_) => Err(self.err(format!(
                        "{} reading {} '{t}' is not a number",
                        self.tok[0],
                        i - start + 1
                    ))),
                }
            })
            .collect()
    }

    fn count(&self, i: usize, what: &str) -> Result<usize, IoError> {
        let t = self.get(i, what)?;
        t.parse::<usize>()
            .map_err(|_| self.err(format!("{} {what} '{t}' is not a count", self.tok[0])))
    }

    /// The line must have exactly `expected` fields after the message type.
    fn expect_len(&self, expected: usize, what: impl FnOnce() -> String) -> Result<(), IoError> {
        let have = self.tok.len() - 1;
        if have == expected {
            Ok(())
        } else {
            Err(self.err(format!(
                "{} {}, so the line should have {expected} fields, but it has {have}",
                self.tok[0],
                what()
            )))
        }
    }

    fn stamp(&self) -> Result<f64, IoError> {
        // ipc_timestamp ipc_hostname logger_timestamp end every message.
        self.f64(self.tok.len() - 3, "ipc_timestamp")
    }

    fn pose(&self, i: usize, what: &str) -> Result<Pose2, IoError> {
        Ok(Pose2::new(
            self.f64(i, what)?,
            self.f64(i + 1, what)?,
            self.f64(i + 2, what)?,
        ))
    }
}

fn parse_flaser(l: &Line<'_>, range_max: f32) -> Result<LaserLine, IoError> {
    // FLASER n r1..rn x y theta odom_x odom_y odom_theta ts host lts
    let n = l.count(1, "num_readings")?;
    if n.checked_add(10) != Some(l.tok.len() - 1) {
        let have = (l.tok.len() - 1).saturating_sub(10);
        return Err(l.err(format!(
            "FLASER declares {n} readings but has {have} (expected {} fields after FLASER, found {})",
            n + 10,
            l.tok.len() - 1
        )));
    }
    if n < 2 {
        return Err(l.err(format!(
            "FLASER with {n} readings: at least 2 are needed to place the beams"
        )));
    }
    let ranges = l.ranges(2, n)?;
    let robot = l.pose(2 + n, "pose")?;
    let odom = l.pose(5 + n, "odometry pose")?;
    Ok(LaserLine {
        scan: LaserScan {
            stamp: l.stamp()?,
            acquired: l.stamp()?,
            angle_min: -FRAC_PI_2,
            angle_increment: PI / (n - 1) as f64,
            range_min: 0.0,
            range_max,
            ranges,
        },
        odom: Some(odom),
        robot: Some(robot),
        offset: None,
    })
}

/// RAWLASER1 and ROBOTLASER1 share their first part:
/// `type start_angle fov angular_res max_range accuracy remission_mode n r1..rn m rem1..remm`.
/// Returns the scan (without stamp) and the index of the first field after the remissions.
fn parse_laser_common(l: &Line<'_>) -> Result<(LaserScan, usize), IoError> {
    let _laser_type = l.f64(1, "laser_type")?;
    let start_angle = l.f64(2, "start_angle")?;
    let _fov = l.f64(3, "field_of_view")?;
    let res = l.f64(4, "angular_resolution")?;
    let max_range = l.f64(5, "maximum_range")?;
    let _accuracy = l.f64(6, "accuracy")?;
    let _remission_mode = l.f64(7, "remission_mode")?;
    let n = l.count(8, "num_readings")?;
    let m_at = n.saturating_add(9);
    if l.tok.len() <= m_at.saturating_add(3) {
        return Err(l.err(format!(
            "{} declares {n} readings but the line has only {} fields after num_readings (at least {} needed)",
            l.tok[0],
            l.tok.len() - 9,
            n.saturating_add(4)
        )));
    }
    let m = l.tok[m_at].parse::<usize>().map_err(|_| {
        l.err(format!(
            "{} declares {n} readings but the field after them ('{}') is not a remission count: too few or too many readings",
            l.tok[0], l.tok[m_at]
        ))
    })?;
    if m > l.tok.len() {
        return Err(l.err(format!(
            "{} declares {m} remissions, more than the line has fields",
            l.tok[0]
        )));
    }
    let ranges = l.ranges(9, n)?;
    for i in m_at + 1..m_at + 1 + m {
        l.f64(i, "remission")?;
    }
    let scan = LaserScan {
        stamp: 0.0,
        acquired: 0.0,
        angle_min: start_angle,
        angle_increment: res,
        range_min: 0.0,
        range_max: max_range as f32,
        ranges,
    };
    Ok((scan, m_at + 1 + m))
}

fn parse_rawlaser(l: &Line<'_>) -> Result<LaserLine, IoError> {
    let (mut scan, after) = parse_laser_common(l)?;
    let n = scan.ranges.len();
    l.expect_len(after + 2, || {
        format!("declares {n} readings and {} remissions", after - 10 - n)
    })?;
    scan.stamp = l.stamp()?;
    scan.acquired = scan.stamp;
    Ok(LaserLine {
        scan,
        odom: None,
        robot: None,
        offset: None,
    })
}

fn parse_robotlaser(l: &Line<'_>) -> Result<LaserLine, IoError> {
    let (mut scan, after) = parse_laser_common(l)?;
    let n = scan.ranges.len();
    // laser pose, robot pose, tv rv forward_safety side_safety turn_axis, ts host lts
    l.expect_len(after + 13, || {
        format!("declares {n} readings and {} remissions", after - 10 - n)
    })?;
    let laser = l.pose(after, "laser pose")?;
    let robot = l.pose(after + 3, "robot pose")?;
    for i in after + 6..after + 11 {
        l.f64(i, "velocity/safety field")?;
    }
    scan.stamp = l.stamp()?;
    scan.acquired = scan.stamp;
    Ok(LaserLine {
        scan,
        odom: Some(robot),
        robot: Some(robot),
        offset: Some(robot.between(&laser)),
    })
}

pub(crate) fn read(path: &Path, bytes: &[u8], opts: &ReadOptions) -> Result<Log, IoError> {
    let mut odom_lines: Vec<Odometry> = Vec::new();
    let mut lasers: BTreeMap<&'static str, Vec<LaserLine>> = BTreeMap::new();
    let mut unknown: BTreeMap<String, usize> = BTreeMap::new();
    let mut range_max = FLASER_DEFAULT_RANGE_MAX;
    let mut range_max_param: Option<f32> = None;
    let mut frontlaser_offset: Option<String> = None;

    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let no = i + 1;
        let trimmed = raw.trim_ascii();
        if trimmed.is_empty() || trimmed[0] == b'#' {
            continue;
        }
        let text = std::str::from_utf8(trimmed)
            .map_err(|_| IoError::line(path, no, "line is not valid UTF-8 text"))?;
        let tok: Vec<&str> = text.split_ascii_whitespace().collect();
        let l = Line { path, no, tok };
        match l.tok[0] {
            "ODOM" => {
                // ODOM x y theta tv rv accel ts host lts
                l.expect_len(9, || "has x y theta tv rv accel and the timestamps".into())?;
                let pose = l.pose(1, "pose")?;
                for j in 4..7 {
                    l.f64(j, "velocity")?;
                }
                odom_lines.push(Odometry {
                    stamp: l.stamp()?,
                    pose,
                    speed: Some(l.f64(4, "velocity")?),
                });
            }
            "FLASER" => lasers
                .entry("FLASER")
                .or_default()
                .push(parse_flaser(&l, range_max)?),
            "RAWLASER1" => lasers
                .entry("RAWLASER1")
                .or_default()
                .push(parse_rawlaser(&l)?),
            "ROBOTLASER1" => lasers
                .entry("ROBOTLASER1")
                .or_default()
                .push(parse_robotlaser(&l)?),
            "PARAM" => match (l.tok.get(1).copied(), l.tok.get(2).copied()) {
                (Some("robot_front_laser_max"), Some(_)) => {
                    let v = l.f64(2, "robot_front_laser_max")?;
                    if v <= 0.0 {
                        return Err(
                            l.err(format!("PARAM robot_front_laser_max {v} is not positive"))
                        );
                    }
                    range_max = v as f32;
                    range_max_param = Some(range_max);
                }
                (Some("robot_frontlaser_offset"), Some(v)) => {
                    frontlaser_offset = Some(v.to_string())
                }
                _ => {}
            },
            "SYNC" | "NEFF" => {}
            other => *unknown.entry(other.to_string()).or_default() += 1,
        }
    }

    // Which laser message type is the scan stream.
    let present: Vec<&str> = LASER_TYPES
        .iter()
        .copied()
        .filter(|t| lasers.contains_key(t))
        .collect();
    let laser_type: &str = match opts.scan_topic.as_deref() {
        Some(t) if LASER_TYPES.contains(&t) => {
            if !lasers.contains_key(t) {
                return Err(IoError::format(
                    path,
                    format!("--scan-topic {t}: the log has no {t} lines"),
                ));
            }
            t
        }
        Some(t) => {
            return Err(IoError::format(
                path,
                format!(
                    "--scan-topic {t} is not a CARMEN laser message (FLASER, ROBOTLASER1, RAWLASER1)"
                ),
            ));
        }
        None => match present.as_slice() {
            [] if bytes.is_empty() => return Err(IoError::format(path, "empty file")),
            [] => {
                return Err(IoError::format(
                    path,
                    "no laser messages (FLASER, ROBOTLASER1 or RAWLASER1) in the log",
                ));
            }
            [one] => one,
            many => {
                let v: Vec<String> = many
                    .iter()
                    .map(|t| format!("{t} ({})", lasers[t].len()))
                    .collect();
                return Err(IoError::format(
                    path,
                    format!(
                        "several laser message types ({}); choose one with --scan-topic",
                        v.join(", ")
                    ),
                ));
            }
        },
    };
    let laser = lasers.remove(laser_type).unwrap_or_default();

    let mut notes = Vec::new();
    let mut laser = laser;
    let stamps = StampOrder::of(&laser);
    let ignore_stamps = match opts.ignore_stamps {
        Detect::Off => false,
        Detect::On => true,
        Detect::Auto => !stamps.usable(),
    };
    let stamps_detection = stamps.detection(opts.ignore_stamps, ignore_stamps);
    let mut odom_source = "ODOM";
    let use_laser_pose = match opts.odom_topic.as_deref() {
        None => odom_lines.is_empty() || ignore_stamps,
        Some("ODOM") if ignore_stamps => {
            return Err(IoError::format(
                path,
                format!(
                    "--odom-topic ODOM: the scan stamps are ignored ({}), so ODOM lines cannot be matched to scans; use the odometry of {laser_type}",
                    stamps_detection.evidence
                ),
            ));
        }
        Some("ODOM") => false,
        Some(t) if t == laser_type => true,
        Some(t) => {
            return Err(IoError::format(
                path,
                format!("--odom-topic {t}: use ODOM or the laser message type {laser_type}"),
            ));
        }
    };
    if ignore_stamps {
        if laser.iter().any(|l| l.odom.is_none()) {
            return Err(IoError::format(
                path,
                format!(
                    "the scan stamps cannot place the scans in the odometry stream ({}) and {laser_type} lines carry no odometry pose",
                    stamps_detection.evidence
                ),
            ));
        }
        // File order is the recording order; the clock is synthesized from the motion.
        let mut t = 0.0;
        let mut previous: Option<Pose2> = None;
        for l in laser.iter_mut() {
            let pose = l.odom.expect("checked above");
            if let Some(p) = previous {
                t += synthesized_interval(&p.between(&pose));
            }
            previous = Some(pose);
            l.scan.stamp = t;
            l.scan.acquired = t;
        }
        if !odom_lines.is_empty() {
            notes.push(format!(
                "{} ODOM lines not used: with the stamps ignored they cannot be matched to the scans",
                odom_lines.len()
            ));
        }
        notes.push(format!(
            "scan stamps replaced by a clock synthesized from the odometry (at least {SYNTHESIZED_MIN_INTERVAL} s per scan, at most {SYNTHESIZED_SPEED} m/s and rad/s): outputs carry these times"
        ));
    }
    let recorded_poses: Vec<StampedPose> = laser
        .iter()
        .filter_map(|l| {
            l.robot.map(|pose| StampedPose {
                stamp: l.scan.stamp,
                pose,
            })
        })
        .collect();
    let mut odometry = if use_laser_pose {
        let v: Vec<Odometry> = laser
            .iter()
            .filter_map(|l| {
                l.odom.map(|pose| Odometry {
                    stamp: l.scan.stamp,
                    pose,
                    speed: None,
                })
            })
            .collect();
        if v.is_empty() {
            notes.push(format!(
                "no ODOM lines and {laser_type} has no pose: the log has no odometry"
            ));
        } else {
            odom_source = laser_type;
            let which = if laser_type == "FLASER" {
                "odometry triple"
            } else {
                "robot pose"
            };
            let why = if ignore_stamps {
                "the stamps are ignored"
            } else {
                "no ODOM lines"
            };
            notes.push(format!(
                "{why}: odometry taken from the {which} of {laser_type}"
            ));
        }
        v
    } else {
        odom_lines
    };

    let laser_offset = match laser.iter().find_map(|l| l.offset) {
        Some(first) => {
            let dev = laser
                .iter()
                .filter_map(|l| l.offset)
                .map(|o| first.between(&o))
                .map(|d| d.norm().max(d.theta.abs()))
                .fold(0.0, f64::max);
            if dev > 1e-3 {
                notes.push(format!(
                    "{laser_type} laser pose relative to the robot varies by up to {dev:.4} (m or rad); the first one is used"
                ));
            }
            first
        }
        None => {
            let mut n = format!(
                "{laser_type} carries no laser pose relative to the robot: laser_offset = identity"
            );
            if let Some(v) = &frontlaser_offset
                && v.parse::<f64>() != Ok(0.0)
            {
                n.push_str(&format!(
                    " (PARAM robot_frontlaser_offset {v} is not applied: whether FLASER poses are of the robot or of the laser differs between logs)"
                ));
            }
            notes.push(n);
            Pose2::IDENTITY
        }
    };
    if laser_type == "FLASER" {
        notes.push(match range_max_param {
            Some(r) => format!("FLASER range_max = {r} m from PARAM robot_front_laser_max"),
            None => format!("FLASER range_max = {FLASER_DEFAULT_RANGE_MAX} m (default; no PARAM robot_front_laser_max)"),
        });
    }
    if !unknown.is_empty() {
        let total: usize = unknown.values().sum();
        let v: Vec<String> = unknown.iter().map(|(k, n)| format!("{k} ({n})")).collect();
        notes.push(format!(
            "skipped {total} lines of unknown message types: {}",
            v.join(", ")
        ));
    }

    let mut scans: Vec<LaserScan> = laser.into_iter().map(|l| l.scan).collect();
    // A CARMEN logger writes messages as they arrive: file order is the recording order.
    let scan_ranks: Vec<u64> = (0..scans.len() as u64).collect();
    let late = crate::log::late_in_recording_order(&scan_ranks, &scans);
    let apply = match opts.acquisition_order {
        _ if ignore_stamps => false,
        Detect::Off => false,
        Detect::On => true,
        Detect::Auto => late > 0,
    };
    let acquisition = if ignore_stamps {
        Detection {
            quirk: "acquisition_order".into(),
            mode: opts.acquisition_order,
            applied: false,
            evidence: "the stamps are ignored: scans are in file order, their recording order"
                .into(),
            flag: "--acquisition-order=auto|on|off".into(),
        }
    } else {
        crate::log::acquisition_order_detection(
            opts.acquisition_order,
            apply,
            Some(late),
            scans.len(),
            None,
        )
    };
    let detections = vec![stamps_detection, acquisition];
    if ignore_stamps {
        // Already in file order, stamped in it.
    } else if apply {
        let (s, o, note) = crate::log::in_acquisition_order(
            scan_ranks
                .into_iter()
                .zip(std::mem::take(&mut scans))
                .collect(),
            (0..).zip(std::mem::take(&mut odometry)).collect(),
        );
        (scans, odometry) = (s, o);
        notes.push(note);
    } else {
        // Stable sorts: the corrected logs have coarse or repeated stamps, so file order must
        // survive for equal stamps.
        scans.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
        odometry.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
    }
    // `read_log` truncates to `max_scans` after the detections, which read the whole log.
    Ok(Log {
        source: format!(
            "CARMEN log {} (scans {laser_type}, odometry {odom_source})",
            path.display()
        ),
        scans,
        odometry,
        laser_offset,
        notes,
        detections,
        recorded_poses: {
            let mut p = recorded_poses;
            p.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
            p
        },
    })
}

/// The clock of a log whose stamps are ignored: each scan comes at least this many seconds
/// after the one before...
pub const SYNTHESIZED_MIN_INTERVAL: f64 = 1.0;
/// ...and late enough that the odometry between them moves at most this fast (m/s and rad/s).
pub const SYNTHESIZED_SPEED: f64 = 0.5;

/// Seconds between two scans `motion` apart on the synthesized clock. The log's timing is
/// lost, so the clock makes every step a walk: speeds stay below 0.5 m/s and 0.5 rad/s and
/// change by at most that per second, well inside the trackers' motion limits (2 m/s² and
/// 4 rad/s²), which can then doubt no step — rates that were never recorded are no evidence.
/// Subsampled corrected logs step up to 3 m between scans; one synthesized second per scan
/// made Cartographer's tracker clamp two of Örebro's steps and break the map.
pub fn synthesized_interval(motion: &Pose2) -> f64 {
    let by_travel = motion.norm() / SYNTHESIZED_SPEED;
    let by_turn = motion.theta.abs() / SYNTHESIZED_SPEED;
    SYNTHESIZED_MIN_INTERVAL.max(by_travel).max(by_turn)
}

/// Largest fraction of consecutive scans (in file order) that may repeat the stamp before
/// them for the stamps to place scans in time. Some corrected CARMEN logs print every stamp
/// as 0, or with six significant digits (all 1.01893e+09), so that no scan can be matched to
/// odometry by time. Stamps that go back (Intel's late deliveries) are not counted: the
/// acquisition order handles those.
pub const REPEATED_STAMP_FRACTION: f64 = 0.1;

/// How the scan stamps run in file order.
struct StampOrder {
    repeated: usize,
    pairs: usize,
    distinct: usize,
}

impl StampOrder {
    fn of(laser: &[LaserLine]) -> StampOrder {
        let mut sorted: Vec<f64> = laser.iter().map(|l| l.scan.stamp).collect();
        sorted.sort_by(f64::total_cmp);
        sorted.dedup();
        StampOrder {
            repeated: laser
                .windows(2)
                .filter(|w| w[1].scan.stamp == w[0].scan.stamp)
                .count(),
            pairs: laser.len().saturating_sub(1),
            distinct: sorted.len(),
        }
    }

    fn usable(&self) -> bool {
        self.repeated as f64 <= REPEATED_STAMP_FRACTION * self.pairs as f64
    }

    fn detection(&self, mode: Detect, applied: bool) -> Detection {
        Detection {
            quirk: "ignore_stamps".into(),
            mode,
            applied,
            evidence: format!(
                "{} of {} consecutive scans repeat the stamp before them ({} distinct stamps); above {:.0} % the stamps cannot match scans to odometry by time",
                self.repeated,
                self.pairs,
                self.distinct,
                REPEATED_STAMP_FRACTION * 100.0
            ),
            flag: "--ignore-stamps=auto|on|off".into(),
        }
    }
}
