//! What a log holds, in figures (`slam inspect`): scans, beams, rates, stamp gaps and how
//! well the odometry covers the scans.

use std::fmt;

use crate::Log;

/// Intervals between consecutive scans longer than this count as gaps, seconds (Intel has
/// 221 of them; the benchmark lasers run at 5–40 Hz).
pub const GAP: f64 = 1.0;

/// A log's figures. Beams are classified as the engine classifies them
/// ([`slam_core::Scan::from_readings`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    pub scans: usize,
    /// Beams per scan: fewest, median, most.
    pub beams: (usize, usize, usize),
    pub hits: usize,
    pub no_returns: usize,
    pub invalid: usize,
    /// First and last scan stamp, seconds.
    pub first: f64,
    pub last: f64,
    /// Median interval between consecutive scans, seconds.
    pub median_interval: f64,
    /// Intervals longer than [`GAP`], and the longest with the index of the scan after it.
    pub gaps: usize,
    pub longest_gap: (f64, usize),
    /// Scans stamped before the scan read before them (a log read in acquisition order).
    pub out_of_order: usize,
    /// Distinct (range_min, range_max) and (angle_min, angle_increment) declarations.
    pub range_limits: Vec<(f32, f32)>,
    pub angles: Vec<(f64, f64)>,
    pub odometry: usize,
    /// Scans whose acquisition time lies within the odometry's time span.
    pub scans_within_odometry: usize,
    /// Longest interval between odometry samples, seconds, and the stamp it starts at.
    pub longest_odometry_gap: (f64, f64),
}

/// The figures of `log`.
pub fn summarize(log: &Log) -> Summary {
    let mut beams: Vec<usize> = log.scans.iter().map(|s| s.ranges.len()).collect();
    beams.sort_unstable();
    let (mut hits, mut no_returns, mut invalid) = (0, 0, 0);
    for s in &log.scans {
        // The rule of `Scan::from_readings`, without building the beams.
        for &r in &s.ranges {
            if r.is_nan() || r < s.range_min.max(0.0) {
                invalid += 1;
            } else if r >= s.range_max {
                no_returns += 1;
            } else {
                hits += 1;
            }
        }
    }
    let mut intervals: Vec<f64> = log
        .scans
        .windows(2)
        .map(|w| w[1].stamp - w[0].stamp)
        .collect();
    let gaps = intervals.iter().filter(|&&d| d > GAP).count();
    let longest_gap =
        intervals.iter().enumerate().fold(
            (0.0, 0),
            |(g, i), (k, &d)| if d > g { (d, k + 1) } else { (g, i) },
        );
    let out_of_order = intervals.iter().filter(|&&d| d < 0.0).count();
    intervals.sort_by(f64::total_cmp);
    let median_interval = intervals.get(intervals.len() / 2).copied().unwrap_or(0.0);
    let mut range_limits: Vec<(f32, f32)> = Vec::new();
    let mut angles: Vec<(f64, f64)> = Vec::new();
    for s in &log.scans {
        if !range_limits.contains(&(s.range_min, s.range_max)) {
            range_limits.push((s.range_min, s.range_max));
        }
        if !angles.contains(&(s.angle_min, s.angle_increment)) {
            angles.push((s.angle_min, s.angle_increment));
        }
    }
    let odom = &log.odometry;
    let span = odom
        .first()
        .zip(odom.last())
        .map(|(a, b)| (a.stamp, b.stamp));
    let scans_within_odometry = span.map_or(0, |(a, b)| {
        log.scans
            .iter()
            .filter(|s| s.acquired >= a && s.acquired <= b)
            .count()
    });
    let longest_odometry_gap = odom.windows(2).fold((0.0, 0.0), |(g, at), w| {
        let d = w[1].stamp - w[0].stamp;
        if d > g { (d, w[0].stamp) } else { (g, at) }
    });
    let stamps = log.scans.iter().map(|s| s.stamp);
    Summary {
        scans: log.scans.len(),
        beams: match beams.as_slice() {
            [] => (0, 0, 0),
            b => (b[0], b[b.len() / 2], b[b.len() - 1]),
        },
        hits,
        no_returns,
        invalid,
        first: stamps.clone().fold(f64::INFINITY, f64::min),
        last: stamps.fold(f64::NEG_INFINITY, f64::max),
        median_interval,
        gaps,
        longest_gap,
        out_of_order,
        range_limits,
        angles,
        odometry: odom.len(),
        scans_within_odometry,
        longest_odometry_gap,
    }
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let span = if self.scans > 0 {
            self.last - self.first
        } else {
            0.0
        };
        let rate = if span > 0.0 {
            (self.scans - 1) as f64 / span
        } else {
            0.0
        };
        let (lo, med, hi) = self.beams;
        let total = (self.hits + self.no_returns + self.invalid).max(1) as f64;
        writeln!(
            f,
            "scans: {} over {span:.1} s ({:.6} … {:.6}), {rate:.2} Hz, median interval {:.3} s",
            self.scans, self.first, self.last, self.median_interval
        )?;
        writeln!(
            f,
            "beams per scan: {lo} / {med} / {hi} (fewest / median / most); readings: {} hits ({:.1} %), {} no-returns ({:.1} %), {} invalid ({:.1} %)",
            self.hits,
            100.0 * self.hits as f64 / total,
            self.no_returns,
            100.0 * self.no_returns as f64 / total,
            self.invalid,
            100.0 * self.invalid as f64 / total
        )?;
        let list = |v: Vec<String>| v.join(", ");
        writeln!(
            f,
            "declared: range {}; angles {}",
            list(
                self.range_limits
                    .iter()
                    .map(|(a, b)| format!("{a}–{b} m"))
                    .collect()
            ),
            list(
                self.angles
                    .iter()
                    .map(|(a, d)| format!("from {:.3}° by {:.4}°", a.to_degrees(), d.to_degrees()))
                    .collect()
            )
        )?;
        writeln!(
            f,
            "stamp gaps over {GAP} s: {} (longest {:.3} s, before scan {}); scans stamped before the scan read before them: {}",
            self.gaps, self.longest_gap.0, self.longest_gap.1, self.out_of_order
        )?;
        write!(
            f,
            "odometry: {} samples; {} of {} scans within its time span; longest interval {:.3} s (from {:.6})",
            self.odometry,
            self.scans_within_odometry,
            self.scans,
            self.longest_odometry_gap.0,
            self.longest_odometry_gap.1
        )
    }
}
