use slam_core::{Pose2, StampedPose};

use crate::Detect;
use crate::detect::Detection;

/// One laser scan as recorded. Beam `i` points at `angle_min + i * angle_increment` in the
/// laser frame. Ranges are kept exactly as in the input (including values ≥ `range_max`,
/// which mean "no return", and any inf/NaN a ROS driver wrote, see REP 117).
#[derive(Clone, Debug, PartialEq)]
pub struct LaserScan {
    /// Seconds; for the benchmark logs the CARMEN `ipc_timestamp`. Outputs name the scan by it.
    pub stamp: f64,
    /// When the scan was taken, seconds: the time odometry is interpolated at and the order
    /// scans are processed in. The stamp itself unless the log was read in acquisition order
    /// ([`acquisition_times`]).
    pub acquired: f64,
    pub angle_min: f64,
    pub angle_increment: f64,
    pub range_min: f32,
    pub range_max: f32,
    pub ranges: Vec<f32>,
}

/// A pose of the robot base in the odometry frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Odometry {
    pub stamp: f64,
    pub pose: Pose2,
    /// Forward speed the message reports (`twist.twist.linear.x`, CARMEN `tv`), m/s, when it
    /// has one; only [`Log::direction_from_twist`] reads it.
    pub speed: Option<f64>,
}

/// A whole log in memory, scans and odometry each sorted by stamp.
#[derive(Clone, Debug, Default)]
pub struct Log {
    /// What was read, for messages and `run.json` (e.g. the path and topics).
    pub source: String,
    pub scans: Vec<LaserScan>,
    pub odometry: Vec<Odometry>,
    /// Pose of the laser in the robot base frame (from `tf_static` or the log's laser pose).
    pub laser_offset: Pose2,
    /// Things the reader noticed and worked around, shown to the user (never silently dropped).
    pub notes: Vec<String>,
    /// Input quirks looked for, with what was found and done ([`crate::detect`]).
    pub detections: Vec<Detection>,
    /// Robot poses the log records with its scans, by scan stamp (CARMEN `FLASER` and
    /// `ROBOTLASER1`; empty for other formats). In a corrected log they are another SLAM
    /// system's solution: a reference trajectory, not independent ground truth.
    pub recorded_poses: Vec<StampedPose>,
}

/// Acquisition times of messages given in the order they were recorded, from stamps that are
/// delivery times: a message is taken no later than its stamp and before every later
/// message's, so its time is at most the smallest stamp from it on (the lower monotone
/// envelope). Messages that share an envelope value (a run of delayed ones followed by the
/// one that bounds them) are spread evenly between the previous time and that value.
/// Intel's scans and odometry carry CARMEN IPC stamps of this kind: 631 scans are stamped
/// later than the next scan recorded, by up to 0.9 s (docs/evaluation.md). Stamps already in
/// order come back unchanged.
pub fn acquisition_times(stamps: &[f64]) -> Vec<f64> {
    let n = stamps.len();
    let mut envelope = stamps.to_vec();
    for i in (0..n.saturating_sub(1)).rev() {
        envelope[i] = envelope[i].min(envelope[i + 1]);
    }
    let mut times = envelope.clone();
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && envelope[j + 1] == envelope[i] {
            j += 1;
        }
        let k = j - i + 1;
        // A run at the very start has no previous time: it keeps the envelope value.
        if k > 1 && i > 0 {
            let previous = times[i - 1];
            for m in 0..k {
                times[i + m] = previous + (envelope[i] - previous) * (m + 1) as f64 / k as f64;
            }
        }
        i = j + 1;
    }
    times
}

/// Scans and odometry in the order they were recorded (`rank`: ROS1 `header.seq`, CARMEN file
/// order), timed by [`acquisition_times`]: each scan's `acquired` and each odometry sample's
/// `stamp` become the estimate; scan stamps stay as recorded. Also returns a note saying how
/// many of each were re-timed.
/// Each stamp in recording order with whether it is broken (more than [`MAX_DELIVERY_LAG`]
/// before the latest stamp recorded before it); a broken one is replaced by that latest stamp.
fn unbroken_stamps(stamps: impl Iterator<Item = f64>) -> Vec<(f64, bool)> {
    let mut latest = f64::NEG_INFINITY;
    stamps
        .map(|t| {
            let broken = t < latest - MAX_DELIVERY_LAG;
            latest = latest.max(t);
            if broken { (latest, true) } else { (t, false) }
        })
        .collect()
}

/// Seconds by which a message may be stamped before one recorded earlier and still count as
/// delivered late (Intel's scans: up to 0.9 s). Beyond it the stamp is broken: the corrected
/// Intel CARMEN log holds 864 `ODOM` lines stamped 0 among its timed ones, and in recording
/// order their zeros pulled every odometry time to 0 (0.3 m of odometry over 500 m driven).
pub const MAX_DELIVERY_LAG: f64 = 10.0;

pub(crate) fn in_acquisition_order(
    mut scans: Vec<(u64, LaserScan)>,
    mut odometry: Vec<(u64, Odometry)>,
) -> (Vec<LaserScan>, Vec<Odometry>, String) {
    scans.sort_by_key(|(rank, _)| *rank);
    odometry.sort_by_key(|(rank, _)| *rank);
    // A stamp far earlier than one recorded before it is broken, not late: one such stamp
    // would pull every earlier message's time down to it. Odometry samples with one are
    // dropped; a scan's counts as the latest stamp before it.
    let checked = unbroken_stamps(odometry.iter().map(|(_, o)| o.stamp));
    let before = odometry.len();
    let odometry: Vec<(u64, Odometry)> = odometry
        .into_iter()
        .zip(checked)
        .filter(|(_, (_, broken))| !broken)
        .map(|(o, _)| o)
        .collect();
    let broken_odometry = before - odometry.len();
    let scan_stamps: Vec<f64> = unbroken_stamps(scans.iter().map(|(_, s)| s.stamp))
        .into_iter()
        .map(|(t, _)| t)
        .collect();
    let scan_times = acquisition_times(&scan_stamps);
    let odom_times = acquisition_times(&odometry.iter().map(|(_, o)| o.stamp).collect::<Vec<_>>());
    let (n_scans, n_odom) = (scans.len(), odometry.len());
    let (mut scans_moved, mut odom_moved) = (0, 0);
    let scans = scans
        .into_iter()
        .zip(scan_times)
        .map(|((_, mut s), t)| {
            scans_moved += usize::from(t != s.stamp);
            s.acquired = t;
            s
        })
        .collect();
    let odometry = odometry
        .into_iter()
        .zip(odom_times)
        .map(|((_, mut o), t)| {
            odom_moved += usize::from(t != o.stamp);
            o.stamp = t;
            o
        })
        .collect();
    let mut note = format!(
        "acquisition order: scans and odometry in recording order, {scans_moved} of {n_scans} scans and {odom_moved} of {n_odom} odometry samples timed before their stamp (a later-recorded message has an earlier stamp); outputs keep the scans' stamps"
    );
    if broken_odometry > 0 {
        note.push_str(&format!(
            "; {broken_odometry} odometry samples dropped, stamped more than {MAX_DELIVERY_LAG} s before a sample recorded earlier (broken stamps, e.g. 0)"
        ));
    }
    (scans, odometry, note)
}

/// How many scans, taken in recording order (`ranks[i]` is scan i's rank), carry a later stamp
/// than the scan recorded after them.
pub(crate) fn late_in_recording_order(ranks: &[u64], scans: &[LaserScan]) -> usize {
    let mut ranked: Vec<(u64, f64)> = ranks
        .iter()
        .copied()
        .zip(scans.iter().map(|s| s.stamp))
        .collect();
    ranked.sort_by_key(|(rank, _)| *rank);
    ranked.windows(2).filter(|w| w[0].1 > w[1].1).count()
}

/// What the reader found and did about the recording order. `late`: scans stamped later than
/// the next one recorded, when the recording order is known; `unknown`: why it is not.
pub(crate) fn acquisition_order_detection(
    mode: Detect,
    applied: bool,
    late: Option<usize>,
    scans: usize,
    unknown: Option<&str>,
) -> Detection {
    let evidence = match (late, unknown) {
        (Some(0), _) => format!("all {scans} scans are in stamp order in their recording order"),
        (Some(n), _) => format!(
            "{n} of {scans} scans are stamped later than the scan recorded after them: the stamps are delivery times"
        ),
        (None, Some(why)) => format!("the recording order is unknown: {why}"),
        (None, None) => "the recording order is unknown".to_owned(),
    };
    Detection {
        quirk: "acquisition_order".into(),
        mode,
        applied,
        evidence,
        flag: "--acquisition-order=auto|on|off".into(),
    }
}

impl Log {
    /// Places the beams of 180- and 360-beam scans as CARMEN's front laser records them:
    /// 1° (0.5°) apart from −90°, the last at +89° (+89.5°). The benchmark bags' converter had
    /// no angles to go by (FLASER lines carry none) and spread the beams evenly over ±90°,
    /// π/(n − 1) apart, which stretches a 180-beam fan by 0.56 % (its ends 1° off the 1°
    /// grid). 181- and 361-beam scans are the same either way. Returns how many scans were
    /// changed.
    pub fn carmen_beam_angles(&mut self) -> usize {
        let mut changed = 0;
        for s in &mut self.scans {
            let step = match s.ranges.len() {
                180 | 181 => std::f64::consts::PI / 180.0,
                360 | 361 => std::f64::consts::PI / 360.0,
                _ => continue,
            };
            let min = -std::f64::consts::FRAC_PI_2;
            if s.angle_min != min || s.angle_increment != step {
                s.angle_min = min;
                s.angle_increment = step;
                changed += 1;
            }
        }
        changed
    }

    /// Repairs odometry that loses the direction of travel: an increment between two samples
    /// whose pose moves forward while both samples' reported speed is negative (the robot was
    /// reversing) gets its translation reversed, and the poses are chained again from the
    /// first. FR079's odometry integrates the unsigned speed: in 308 of the 320 increments
    /// with a speed below −0.05 m/s its pose moves forward, and it never moves backward. Returns
    /// how many increments were reversed; samples without a speed are left as they are.
    pub fn direction_from_twist(&mut self) -> usize {
        let mut reversed = 0;
        let Some(first) = self.odometry.first() else {
            return 0;
        };
        let mut chained = first.pose;
        let mut previous = first.pose;
        for k in 1..self.odometry.len() {
            let (a, b) = (self.odometry[k - 1], self.odometry[k]);
            let mut inc = previous.between(&b.pose);
            previous = b.pose;
            let backwards =
                matches!((a.speed, b.speed), (Some(va), Some(vb)) if va < 0.0 && vb < 0.0);
            if backwards && inc.x > 0.0 {
                inc = Pose2::new(-inc.x, -inc.y, inc.theta);
                reversed += 1;
            }
            // Until the first reversal the poses stay exactly as recorded.
            chained = if reversed == 0 {
                b.pose
            } else {
                chained.compose(&inc)
            };
            self.odometry[k].pose = chained;
        }
        reversed
    }

    /// Scan `k` as the stages see it — beams in the robot base frame, classified into hits and
    /// no-returns, invalid readings dropped (`Scan::from_readings`) — with the count of each kind.
    pub fn scan(&self, k: usize) -> (slam_core::Scan, slam_core::scan::BeamCounts) {
        let r = &self.scans[k];
        slam_core::Scan::from_readings(
            r.stamp,
            k as u64,
            &self.laser_offset,
            r.angle_min,
            r.angle_increment,
            r.range_min,
            r.range_max,
            &r.ranges,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A two-beam scan stamped (and taken) at `stamp`.
    fn scan(stamp: f64) -> LaserScan {
        LaserScan {
            stamp,
            acquired: stamp,
            angle_min: 0.0,
            angle_increment: 0.1,
            range_min: 0.0,
            range_max: 10.0,
            ranges: vec![1.0, 1.0],
        }
    }

    #[test]
    fn broken_stamps_do_not_pull_the_acquisition_times_down() {
        let odom = |stamp: f64, x: f64| Odometry {
            stamp,
            pose: Pose2::new(x, 0.0, 0.0),
            speed: None,
        };
        // Odometry at 30, 31, 32 s with a sample stamped 0 among them (a corrected log's
        // junk line); the scan at 31.5 is late by 0.5 s after the one at 31.4.
        let (scans, odometry, note) = in_acquisition_order(
            (0..)
                .zip([scan(30.5), scan(31.5), scan(31.4), scan(0.0)])
                .collect(),
            (0..)
                .zip([
                    odom(30.0, 0.0),
                    odom(31.0, 1.0),
                    odom(0.0, 9.0),
                    odom(32.0, 2.0),
                ])
                .collect(),
        );
        let stamps: Vec<f64> = odometry.iter().map(|o| o.stamp).collect();
        assert_eq!(
            stamps,
            vec![30.0, 31.0, 32.0],
            "the junk sample is dropped: {note}"
        );
        assert!(note.contains("1 odometry samples dropped"), "{note}");
        let acquired: Vec<f64> = scans.iter().map(|s| s.acquired).collect();
        assert_eq!(acquired[0], 30.5);
        assert!(acquired[1] <= 31.4 && acquired[2] <= 31.4, "{acquired:?}");
        assert_eq!(
            acquired[3], 31.5,
            "a broken scan stamp counts as the latest before it"
        );
        assert_eq!(scans[3].stamp, 0.0, "outputs keep the stamp");
    }

    #[test]
    fn carmen_beam_angles_change_only_180_and_360_beam_scans() {
        let scan = |n: usize| LaserScan {
            stamp: 0.0,
            acquired: 0.0,
            angle_min: -std::f64::consts::FRAC_PI_2,
            angle_increment: std::f64::consts::PI / (n - 1) as f64,
            range_min: 0.0,
            range_max: 10.0,
            ranges: vec![1.0; n],
        };
        let mut log = Log {
            scans: vec![scan(180), scan(181), scan(360), scan(361), scan(270)],
            ..Default::default()
        };
        assert_eq!(log.carmen_beam_angles(), 2);
        let deg = std::f64::consts::PI / 180.0;
        let steps: Vec<f64> = log.scans.iter().map(|s| s.angle_increment / deg).collect();
        for (got, want) in steps.iter().zip([1.0, 1.0, 0.5, 0.5, 180.0 / 269.0]) {
            assert!((got - want).abs() < 1e-12, "{steps:?}");
        }
        // The last of 180 beams at +89°, of 360 at +89.5°.
        let last =
            |s: &LaserScan| (s.angle_min + (s.ranges.len() - 1) as f64 * s.angle_increment) / deg;
        assert!(
            (last(&log.scans[0]) - 89.0).abs() < 1e-9 && (last(&log.scans[2]) - 89.5).abs() < 1e-9
        );
        assert_eq!(log.carmen_beam_angles(), 0, "a second pass changes nothing");
    }

    fn sample(stamp: f64, x: f64, theta: f64, speed: Option<f64>) -> Odometry {
        Odometry {
            stamp,
            pose: Pose2::new(x, 0.0, theta),
            speed,
        }
    }

    #[test]
    fn acquisition_times_bound_delayed_stamps_by_later_ones() {
        // In order: unchanged.
        assert_eq!(acquisition_times(&[0.0, 0.2, 0.4]), vec![0.0, 0.2, 0.4]);
        // Message 1 was delivered late (stamp 0.9 after message 2's 0.6): it sits between its
        // neighbours, message 2 keeps its stamp.
        assert_eq!(
            acquisition_times(&[0.0, 0.9, 0.6, 0.8]),
            vec![0.0, 0.3, 0.6, 0.8]
        );
        // A run of two delayed messages and the one bounding them share the span evenly.
        let t = acquisition_times(&[1.0, 2.5, 2.4, 1.6, 2.0]);
        let want = [1.0, 1.2, 1.4, 1.6, 2.0];
        assert!(
            t.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12),
            "{t:?}"
        );
        // A delayed first message takes the first later stamp.
        assert_eq!(acquisition_times(&[0.5, 0.1, 0.3]), vec![0.1, 0.1, 0.3]);
        assert!(acquisition_times(&[]).is_empty());
        // Always non-decreasing and never after the stamp.
        let stamps = [3.0, 1.0, 2.0, 2.0, 5.0, 4.0, 4.5, 6.0];
        let t = acquisition_times(&stamps);
        assert!(t.windows(2).all(|w| w[0] <= w[1]), "{t:?}");
        assert!(t.iter().zip(stamps).all(|(a, s)| *a <= s));
    }

    #[test]
    fn acquisition_order_follows_the_recording_rank_and_keeps_scan_stamps() {
        // Sorted by stamp the delayed scan (rank 1, stamp 0.9) would come last.
        let scans = vec![
            (0, scan(0.0)),
            (2, scan(0.6)),
            (3, scan(0.8)),
            (1, scan(0.9)),
        ];
        let odometry = vec![
            (1, sample(0.5, 0.1, 0.0, None)),
            (0, sample(0.0, 0.0, 0.0, None)),
            (2, sample(0.4, 0.2, 0.0, None)),
        ];
        let (s, o, note) = in_acquisition_order(scans, odometry);
        let stamps: Vec<f64> = s.iter().map(|s| s.stamp).collect();
        let acquired: Vec<f64> = s.iter().map(|s| s.acquired).collect();
        assert_eq!(stamps, vec![0.0, 0.9, 0.6, 0.8]);
        assert_eq!(acquired, vec![0.0, 0.3, 0.6, 0.8]);
        let ox: Vec<f64> = o.iter().map(|o| o.pose.x).collect();
        assert_eq!(ox, vec![0.0, 0.1, 0.2]);
        assert!((o[1].stamp - 0.2).abs() < 1e-12 && o[2].stamp == 0.4);
        assert!(note.contains("1 of 4 scans and 1 of 3 odometry"), "{note}");
    }

    #[test]
    fn increments_driven_backwards_are_reversed_and_the_chain_rebuilt() {
        let mut log = Log {
            odometry: vec![
                sample(0.0, 0.0, 0.0, Some(0.5)),
                sample(0.1, 0.05, 0.0, Some(0.5)),
                // Reversing: the speed is negative, the pose still moves forward.
                sample(0.2, 0.10, 0.0, Some(-0.5)),
                sample(0.3, 0.15, 0.1, Some(-0.5)),
                sample(0.4, 0.20, 0.1, Some(-0.5)),
                // No speed: left as recorded.
                sample(0.5, 0.25, 0.1, None),
            ],
            ..Default::default()
        };
        let original = log.odometry.clone();
        assert_eq!(log.direction_from_twist(), 2);
        let p = |k: usize| log.odometry[k].pose;
        assert_eq!(p(1), original[1].pose);
        // The increment into sample 2 has a positive speed at its start: kept.
        assert!((p(2).x - 0.10).abs() < 1e-12);
        // 2 → 3 and 3 → 4 go backwards by 0.05 m each; the rotation is kept.
        assert!((p(3).x - 0.05).abs() < 1e-12 && (p(3).theta - 0.1).abs() < 1e-12);
        let back = p(3).between(&p(4));
        let rec = original[3].pose.between(&original[4].pose);
        assert!((back.x + rec.x).abs() < 1e-12 && (back.y + rec.y).abs() < 1e-12);
        assert!(back.x < 0.0 && (back.theta - rec.theta).abs() < 1e-12);
        // 4 → 5 as recorded, hung from the rebuilt pose.
        let inc = p(4).between(&p(5));
        let rec = original[4].pose.between(&original[5].pose);
        assert!((inc.x - rec.x).abs() < 1e-12 && (inc.theta - rec.theta).abs() < 1e-12);
        // Nothing to repair without speeds.
        let mut none = Log {
            odometry: original
                .iter()
                .map(|o| Odometry { speed: None, ..*o })
                .collect(),
            ..Default::default()
        };
        assert_eq!(none.direction_from_twist(), 0);
        assert_eq!(none.odometry[4].pose, original[4].pose);
    }
}
