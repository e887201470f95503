/*!
The laser-to-odometry stamp delay, estimated from a log alone (no ground truth).

A delay between the laser's and the odometry's clocks only shows where the turn rate
changes: during a steady turn the odometry rotation between two scan times is the same
whatever the shift. So the estimate compares, for consecutive scan pairs near turns, the
rotation the *scans* see with the odometry's rotation between the shifted scan times:

1. Scan rotation, independent of odometry, by the angle-histogram method of Weiss, Wetzler
   and von Puttkamer (1994): each scan becomes a histogram of the directions of its local
   surface chords (modulo 180°, weighted by the surface length each point stands for,
   Gaussian-smoothed); the rotation between two scans is the circular shift maximising the
   cross-correlation of their histograms, refined by a parabola. Directions do not change
   when the robot translates, so no matching is needed. Only pairs with a confident peak are
   kept. A rectangular building's histogram repeats every 90°, so shifts are searched within
   ±[`DelayOptions::search_deg`] and pairs whose odometry turns more than
   [`DelayOptions::max_rotation_deg`] are skipped.
2. For a candidate delay `d` a pair `(t1, t2)` (`acquired` times) has the residual
   `scan rotation − (h(t2 − d) − h(t1 − d))`, `h` the odometry heading unwrapped and
   interpolated linearly between samples. The delay minimises the sum of Huber losses of the
   residuals over a grid on `[−max_delay, max_delay]`, refined by golden-section search.
3. Its standard error comes from a block bootstrap: the pairs are grouped in blocks of
   consecutive pairs (a turn's errors are correlated: the same odometry samples, the same
   walls), blocks are resampled with replacement (seeded, deterministic) and the grid
   minimum is found again for each replicate.

Sign: the result says each scan was taken `seconds` before its `acquired` time, i.e. the
odometry should be read at `acquired − seconds` (what `slam run --scan-delay` does). Positive
means the laser stamps are late, as on ACES and FR079.
*/

use crate::log::{LaserScan, Log};
use rayon::prelude::*;
use std::f64::consts::PI;
use std::fmt;

/// Parameters of [`estimate_scan_delay`]; the defaults suit the benchmark logs (1° or 0.5°
/// beams at 4–10 Hz, odometry at 5–50 Hz) and the simulator.
#[derive(Clone, Debug, PartialEq)]
pub struct DelayOptions {
    /// Delays searched: `[−max_delay, max_delay]`, seconds (default 0.5). A minimum on the
    /// bound is reported as unavailable.
    pub max_delay: f64,
    /// Spacing of the delay grid, seconds (default 0.005).
    pub grid_step: f64,
    /// Consecutive scans further apart than this are not paired, seconds (default 1.0).
    pub max_pair_gap: f64,
    /// A pair is skipped when the odometry around it has a gap longer than this, seconds
    /// (default 0.5): a turn interpolated across a gap has no timing in it.
    pub max_odometry_gap: f64,
    /// A pair is used only when the odometry heading, within `max_delay` of the pair, spans
    /// at least this, degrees (default 1.0): elsewhere the residual does not depend on the
    /// delay.
    pub min_turn_deg: f64,
    /// Pairs whose odometry rotation (at any delay searched) or scan rotation exceeds this
    /// are skipped, degrees (default 30): beyond it the histogram's 90° periodicity in
    /// rectangular buildings makes the scan rotation ambiguous.
    pub max_rotation_deg: f64,
    /// Shifts searched by the histogram correlation, ± degrees (default 40).
    pub search_deg: f64,
    /// Histogram bin width, degrees (default 0.5).
    pub bin_deg: f64,
    /// Gaussian smoothing of the histogram, degrees (default 1.0).
    pub smoothing_deg: f64,
    /// A direction is taken from a chord at least this long, metres (default 0.15): shorter
    /// chords turn range noise into direction noise.
    pub min_chord: f64,
    /// Minimum normalised correlation (cosine similarity) at the peak (default 0.7).
    pub min_similarity: f64,
    /// Minimum ratio of the peak to the next local maximum at least 4° away (default 1.25).
    pub min_peak_ratio: f64,
    /// Huber threshold of the residuals, degrees (default 1.0).
    pub huber_deg: f64,
    /// Fewest pairs with a confident scan rotation (default 30).
    pub min_pairs: usize,
    /// Fewest bootstrap blocks (default 6).
    pub min_blocks: usize,
    /// Consecutive pairs per bootstrap block (default 5; about 0.5–1 s of a turn).
    pub block_pairs: usize,
    /// Bootstrap replicates (default 200).
    pub bootstrap: usize,
    /// Seed of the bootstrap resampling (default 1).
    pub seed: u64,
    /// An estimate whose bootstrap standard error is larger than this is not well defined
    /// and reported as unavailable, seconds (default 0.05).
    pub max_std_error: f64,
    /// At most this many turning pairs get a scan rotation (default 6000); more are thinned
    /// evenly, block by block, to bound the time.
    pub max_pairs: usize,
}

impl Default for DelayOptions {
    fn default() -> Self {
        DelayOptions {
            max_delay: 0.5,
            grid_step: 0.005,
            max_pair_gap: 1.0,
            max_odometry_gap: 0.5,
            min_turn_deg: 1.0,
            max_rotation_deg: 30.0,
            search_deg: 40.0,
            bin_deg: 0.5,
            smoothing_deg: 1.0,
            min_chord: 0.15,
            min_similarity: 0.7,
            min_peak_ratio: 1.25,
            huber_deg: 1.0,
            min_pairs: 30,
            min_blocks: 6,
            block_pairs: 5,
            bootstrap: 200,
            seed: 1,
            max_std_error: 0.05,
            max_pairs: 6000,
        }
    }
}

/// The estimated delay and the evidence for it.
#[derive(Clone, Debug, PartialEq)]
pub struct DelayEstimate {
    /// Each scan was taken this long before its `acquired` time, seconds (positive: the laser
    /// stamps are late against the odometry).
    pub seconds: f64,
    /// Block-bootstrap standard error of `seconds`.
    pub std_error: f64,
    /// Pairs with a confident scan rotation that entered the cost.
    pub pairs_used: usize,
    /// Consecutive scan pairs near turns (the odometry heading spans at least
    /// [`DelayOptions::min_turn_deg`] within `max_delay` of them), before the scan test.
    pub rotation_pairs: usize,
    /// Consecutive scan pairs in the log.
    pub scan_pairs: usize,
    /// Bootstrap blocks the used pairs form.
    pub blocks: usize,
    /// RMS and median absolute residual (scan rotation − odometry rotation) at the estimate,
    /// degrees.
    pub rms_deg: f64,
    pub median_abs_deg: f64,
    /// The same at zero delay, degrees: how much the shift explains.
    pub rms_deg_at_zero: f64,
    pub median_abs_deg_at_zero: f64,
}

impl fmt::Display for DelayEstimate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:.3} ± {:.4} s from {} of {} turning pairs ({} blocks); residual RMS {:.2}° (median {:.2}°), {:.2}° (median {:.2}°) at zero delay",
            self.seconds,
            self.std_error,
            self.pairs_used,
            self.rotation_pairs,
            self.blocks,
            self.rms_deg,
            self.median_abs_deg,
            self.rms_deg_at_zero,
            self.median_abs_deg_at_zero
        )
    }
}

/// Why no delay could be estimated, in one line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DelayUnavailable {
    pub reason: String,
}

impl fmt::Display for DelayUnavailable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "scan delay not estimated: {}", self.reason)
    }
}

impl std::error::Error for DelayUnavailable {}

fn unavailable<T>(reason: impl Into<String>) -> Result<T, DelayUnavailable> {
    Err(DelayUnavailable {
        reason: reason.into(),
    })
}

/// The rotation of one scan against another from their angle histograms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanRotation {
    /// Rotation of the sensor from the first scan to the second, radians (counter-clockwise
    /// positive, like odometry heading increments).
    pub radians: f64,
    /// Normalised correlation at the peak, in [0, 1].
    pub similarity: f64,
    /// The peak over the next local maximum at least 4° away (infinite when there is none).
    pub peak_ratio: f64,
    /// The peak lies on the edge of the searched shifts (the rotation may be larger).
    pub at_search_bound: bool,
}

/// Angle histogram of a scan's surface directions modulo 180°: `bins` of `opts.bin_deg`.
/// `None` when the scan has too little structure for one.
pub fn angle_histogram(scan: &LaserScan, opts: &DelayOptions) -> Option<Vec<f64>> {
    let n_bins = (180.0 / opts.bin_deg).round() as usize;
    if n_bins < 8 || opts.smoothing_deg.is_nan() || opts.smoothing_deg < 0.0 {
        return None;
    }
    let n = scan.ranges.len();
    let mut pts: Vec<Option<(f64, f64, f64)>> = Vec::with_capacity(n);
    for (i, &r) in scan.ranges.iter().enumerate() {
        let valid = r.is_finite() && r > 0.0 && r >= scan.range_min && r < scan.range_max;
        pts.push(valid.then(|| {
            let a = scan.angle_min + i as f64 * scan.angle_increment;
            let r = r as f64;
            (r * a.cos(), r * a.sin(), r)
        }));
    }
    // Adaptive breakpoint (Borges & Aldon): neighbours on one surface are at most about
    // r·sin(Δa)/sin(λ − Δa) apart for surfaces seen at more than λ = 10° incidence; beyond
    // that they lie on different surfaces and their chord has no direction of a wall.
    let da = scan.angle_increment.abs().max(1e-6);
    let lambda = 10f64.to_radians();
    let break_factor = if da < lambda {
        da.sin() / (lambda - da).sin()
    } else {
        1.0
    };
    let max_walk = 64usize;
    let min_chord2 = opts.min_chord * opts.min_chord;
    let mut hist = vec![0.0f64; n_bins];
    let mut total = 0.0;
    for i in 0..n {
        let Some((x0, y0, _)) = pts[i] else { continue };
        let mut prev = (x0, y0);
        let mut first_step = None;
        for p in pts.iter().take(n.min(i + 1 + max_walk)).skip(i + 1) {
            let Some((x, y, r)) = *p else { break };
            let step2 = (x - prev.0).powi(2) + (y - prev.1).powi(2);
            if step2 > (r * break_factor + 0.03).powi(2) {
                break;
            }
            let w = *first_step.get_or_insert_with(|| step2.sqrt());
            prev = (x, y);
            let (dx, dy) = (x - x0, y - y0);
            if dx * dx + dy * dy >= min_chord2 {
                // The weight is the surface length the point stands for, so a far wall counts
                // as much as near clutter of the same length.
                let phi = dy.atan2(dx).rem_euclid(PI);
                let pos = phi / PI * n_bins as f64;
                let k = pos.floor() as usize % n_bins;
                let frac = pos - pos.floor();
                hist[k] += w * (1.0 - frac);
                hist[(k + 1) % n_bins] += w * frac;
                total += w;
                break;
            }
        }
    }
    if total <= 0.0 {
        return None;
    }
    Some(smooth_circular(&hist, opts.smoothing_deg / opts.bin_deg))
}

fn smooth_circular(h: &[f64], sigma_bins: f64) -> Vec<f64> {
    if sigma_bins <= 0.0 {
        return h.to_vec();
    }
    let n = h.len();
    let radius = ((3.0 * sigma_bins).ceil() as usize).min(n / 2);
    let kernel: Vec<f64> = (0..=radius)
        .map(|k| (-0.5 * (k as f64 / sigma_bins).powi(2)).exp())
        .collect();
    (0..n)
        .map(|i| {
            let mut s = h[i] * kernel[0];
            for (k, w) in kernel.iter().enumerate().skip(1) {
                s += w * (h[(i + k) % n] + h[(i + n - k) % n]);
            }
            s
        })
        .collect()
}

/// The rotation between two scans' angle histograms (from [`angle_histogram`]).
pub fn histogram_rotation(h1: &[f64], h2: &[f64], opts: &DelayOptions) -> Option<ScanRotation> {
    let n = h1.len();
    if n != h2.len() || n == 0 {
        return None;
    }
    let norm =
        (h1.iter().map(|v| v * v).sum::<f64>() * h2.iter().map(|v| v * v).sum::<f64>()).sqrt();
    if norm <= 0.0 {
        return None;
    }
    let max_shift = ((opts.search_deg / opts.bin_deg).round() as i64).clamp(1, n as i64 / 2 - 1);
    // A wall at direction α appears at α − θ in a scan taken at heading θ, so
    // h2(φ) = h1(φ + Δ) for the rotation Δ = θ2 − θ1.
    let corr = |s: i64| -> f64 {
        // h1 rotated left by `off`, paired with h2; two plain dot products vectorise.
        let off = s.rem_euclid(n as i64) as usize;
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        dot(&h1[off..], &h2[..n - off]) + dot(&h1[..off], &h2[n - off..])
    };
    // Coarse pass every 2° (the smoothed peak is wider), then hill-climb on the bins.
    let step = ((2.0 / opts.bin_deg).round() as i64).max(1);
    let coarse: Vec<(i64, f64)> = (-max_shift / step..=max_shift / step)
        .map(|k| (k * step, corr(k * step)))
        .collect();
    let &(mut s, mut c) = coarse.iter().max_by(|a, b| a.1.total_cmp(&b.1))?;
    loop {
        let (l, r) = (corr(s - 1), corr(s + 1));
        if l > c && s > -max_shift {
            (s, c) = (s - 1, l);
        } else if r > c && s < max_shift {
            (s, c) = (s + 1, r);
        } else {
            break;
        }
    }
    let (l, r) = (corr(s - 1), corr(s + 1));
    let denom = l - 2.0 * c + r;
    let sub = if denom < 0.0 {
        (0.5 * (l - r) / denom).clamp(-0.5, 0.5)
    } else {
        0.0
    };
    let separation = (4.0 / opts.bin_deg).round() as i64;
    let second = coarse
        .iter()
        .enumerate()
        .filter(|&(k, &(sk, ck))| {
            (sk - s).abs() >= separation
                && (k == 0 || coarse[k - 1].1 <= ck)
                && (k + 1 == coarse.len() || coarse[k + 1].1 <= ck)
        })
        .map(|(_, &(_, ck))| ck)
        .fold(0.0f64, f64::max);
    Some(ScanRotation {
        radians: (s as f64 + sub) * opts.bin_deg.to_radians(),
        similarity: c / norm,
        peak_ratio: if second > 0.0 {
            c / second
        } else {
            f64::INFINITY
        },
        at_search_bound: s.abs() >= max_shift,
    })
}

/// The rotation of the sensor from scan `a` to scan `b`, from the scans alone.
pub fn scan_rotation(a: &LaserScan, b: &LaserScan, opts: &DelayOptions) -> Option<ScanRotation> {
    histogram_rotation(&angle_histogram(a, opts)?, &angle_histogram(b, opts)?, opts)
}

/// Odometry heading unwrapped along the shorter arc between samples, so that linear
/// interpolation of it is the engine's interpolation and differences are rotations.
struct HeadingTrack {
    t: Vec<f64>,
    h: Vec<f64>,
}

impl HeadingTrack {
    fn new(log: &Log) -> HeadingTrack {
        let mut t = Vec::with_capacity(log.odometry.len());
        let mut h: Vec<f64> = Vec::with_capacity(log.odometry.len());
        for o in &log.odometry {
            let th = o.pose.theta;
            let unwrapped = match h.last() {
                None => th,
                Some(&prev) => prev + slam_core::normalize_angle(th - prev),
            };
            // Samples sharing a stamp: keep the last (the latest word on that instant).
            if t.last() == Some(&o.stamp) {
                *h.last_mut().expect("a stamp has a heading") = unwrapped;
            } else {
                t.push(o.stamp);
                h.push(unwrapped);
            }
        }
        HeadingTrack { t, h }
    }

    /// Heading at `time`, inside the track's span.
    fn at(&self, time: f64) -> f64 {
        let i = self.t.partition_point(|&s| s <= time);
        if i == 0 {
            return self.h[0];
        }
        if i == self.t.len() {
            return self.h[i - 1];
        }
        let (t0, t1) = (self.t[i - 1], self.t[i]);
        let u = (time - t0) / (t1 - t0);
        self.h[i - 1] + (self.h[i] - self.h[i - 1]) * u
    }

    /// `out[k] = heading at time − grid[k]` for an ascending grid: one search, then a walk.
    fn along_grid(&self, time: f64, grid: &[f64], out: &mut [f64]) {
        let mut i = self.t.partition_point(|&s| s <= time - grid[0]);
        for (o, d) in out.iter_mut().zip(grid).rev() {
            let at = time - d;
            while i > 0 && self.t[i - 1] > at {
                i -= 1;
            }
            while i < self.t.len() && self.t[i] <= at {
                i += 1;
            }
            *o = if i == 0 {
                self.h[0]
            } else if i == self.t.len() {
                self.h[i - 1]
            } else {
                let (t0, t1) = (self.t[i - 1], self.t[i]);
                self.h[i - 1] + (self.h[i] - self.h[i - 1]) * ((at - t0) / (t1 - t0))
            };
        }
    }

    /// Span of the heading over `[from, to]` and the longest sample gap touching it, or
    /// `None` when the track does not cover the interval.
    fn span_and_gap(&self, from: f64, to: f64) -> Option<(f64, f64)> {
        if self.t.len() < 2 || from < self.t[0] || to > *self.t.last()? {
            return None;
        }
        let (mut lo, mut hi) = (self.at(from), self.at(from));
        let end = self.at(to);
        lo = lo.min(end);
        hi = hi.max(end);
        let first = self.t.partition_point(|&s| s <= from).max(1);
        let mut gap = 0.0f64;
        let mut i = first;
        while i < self.t.len() {
            gap = gap.max(self.t[i] - self.t[i - 1]);
            if self.t[i] >= to {
                break;
            }
            lo = lo.min(self.h[i]);
            hi = hi.max(self.h[i]);
            i += 1;
        }
        Some((hi - lo, gap))
    }
}

fn huber(r: f64, delta: f64) -> f64 {
    let a = r.abs();
    if a <= delta {
        0.5 * r * r
    } else {
        delta * (a - 0.5 * delta)
    }
}

/// A scan pair with a confident scan rotation.
struct Pair {
    t1: f64,
    t2: f64,
    rotation: f64,
}

/// Estimates how late the laser stamps are against the odometry (see the module docs).
pub fn estimate_scan_delay(
    log: &Log,
    opts: &DelayOptions,
) -> Result<DelayEstimate, DelayUnavailable> {
    let valid = opts.max_delay > 0.0
        && opts.grid_step > 0.0
        && opts.grid_step <= opts.max_delay
        && opts.bin_deg > 0.0
        && opts.huber_deg > 0.0
        && opts.block_pairs > 0;
    if !valid {
        return unavailable(
            "invalid options (max_delay, grid_step, bin_deg, huber_deg and block_pairs must be positive)",
        );
    }
    if log.odometry.len() < 2 {
        return unavailable("the log has no odometry to compare the scans with");
    }
    if log.scans.len() < 2 {
        return unavailable(format!(
            "the log has {} scan(s); pairs of scans are needed",
            log.scans.len()
        ));
    }
    let track = HeadingTrack::new(log);
    let dmax = opts.max_delay;
    let max_rot = opts.max_rotation_deg.to_radians();
    let scan_pairs = log.scans.len() - 1;

    // Pairs near turns, in scan order; the scan order is the log's (by `acquired`).
    let mut turning: Vec<usize> = Vec::new();
    for k in 0..scan_pairs {
        let (t1, t2) = (log.scans[k].acquired, log.scans[k + 1].acquired);
        // `acquired` times may repeat (acquisition order spreads runs) or be NaN: skip those.
        if t2.partial_cmp(&t1) != Some(std::cmp::Ordering::Greater) || t2 - t1 > opts.max_pair_gap {
            continue;
        }
        let Some((span, gap)) = track.span_and_gap(t1 - dmax, t2 + dmax) else {
            continue;
        };
        if span >= opts.min_turn_deg.to_radians() && gap <= opts.max_odometry_gap {
            turning.push(k);
        }
    }
    let rotation_pairs = turning.len();

    // Blocks of consecutive turning pairs, cut every `block_pairs`.
    let mut blocks: Vec<Vec<usize>> = Vec::new();
    for (i, &k) in turning.iter().enumerate() {
        let continues = i > 0 && turning[i - 1] + 1 == k;
        match blocks.last_mut() {
            Some(b) if continues && b.len() < opts.block_pairs => b.push(k),
            _ => blocks.push(vec![k]),
        }
    }
    // Thin evenly by whole blocks so each kept block still holds its correlated pairs.
    if rotation_pairs > opts.max_pairs && opts.max_pairs > 0 {
        let keep = rotation_pairs as f64 / opts.max_pairs as f64;
        let n = blocks.len();
        let kept = ((n as f64 / keep).floor() as usize).max(1);
        blocks = (0..kept)
            .map(|j| std::mem::take(&mut blocks[(j * n) / kept]))
            .collect();
    }

    // Angle histograms of every scan a kept pair holds, once each (consecutive pairs share a
    // scan); each is a function of its scan alone, so computing them on rayon's threads gives
    // the same values as one after the other.
    let mut needed: Vec<usize> = blocks.iter().flatten().flat_map(|&k| [k, k + 1]).collect();
    needed.sort_unstable();
    needed.dedup();
    let histograms: Vec<Option<Vec<f64>>> = needed
        .par_iter()
        .map(|&k| angle_histogram(&log.scans[k], opts))
        .collect();
    let histogram = |k: usize| {
        let i = needed
            .binary_search(&k)
            .expect("every pair's scans have a histogram");
        histograms[i].as_deref()
    };
    let grid: Vec<f64> = {
        let n = (dmax / opts.grid_step).round() as i64;
        (-n..=n).map(|i| i as f64 * opts.grid_step).collect()
    };
    let delta = opts.huber_deg.to_radians();
    // Each block's Huber cost on the grid (the bootstrap only adds rows) and its confident
    // pairs, block by block on rayon's threads, kept in block order.
    let per_block: Vec<(Vec<f64>, Vec<Pair>)> = blocks
        .par_iter()
        .map(|block| {
            let mut row = vec![0.0f64; grid.len()];
            let mut pairs = Vec::new();
            let (mut h1_grid, mut h2_grid) = (vec![0.0; grid.len()], vec![0.0; grid.len()]);
            for &k in block {
                let (Some(h1), Some(h2)) = (histogram(k), histogram(k + 1)) else {
                    continue;
                };
                let Some(rot) = histogram_rotation(h1, h2, opts) else {
                    continue;
                };
                let confident = rot.similarity >= opts.min_similarity
                    && rot.peak_ratio >= opts.min_peak_ratio
                    && !rot.at_search_bound
                    && rot.radians.abs() <= max_rot;
                if !confident {
                    continue;
                }
                let (t1, t2) = (log.scans[k].acquired, log.scans[k + 1].acquired);
                track.along_grid(t1, &grid, &mut h1_grid);
                track.along_grid(t2, &grid, &mut h2_grid);
                let plausible = h1_grid
                    .iter()
                    .zip(&h2_grid)
                    .all(|(a, b)| (b - a).abs() <= max_rot);
                if !plausible {
                    continue;
                }
                for ((c, a), b) in row.iter_mut().zip(&h1_grid).zip(&h2_grid) {
                    *c += huber(rot.radians - (b - a), delta);
                }
                pairs.push(Pair {
                    t1,
                    t2,
                    rotation: rot.radians,
                });
            }
            (row, pairs)
        })
        .collect();
    let mut pairs: Vec<Pair> = Vec::new();
    let mut block_cost: Vec<Vec<f64>> = Vec::new();
    for (row, block_pairs) in per_block {
        if !block_pairs.is_empty() {
            block_cost.push(row);
            pairs.extend(block_pairs);
        }
    }
    let n_blocks = block_cost.len();
    if pairs.len() < opts.min_pairs {
        return unavailable(format!(
            "{} scan pairs with a confident rotation near turns ({rotation_pairs} turning pairs); at least {} are needed",
            pairs.len(),
            opts.min_pairs
        ));
    }
    if n_blocks < opts.min_blocks {
        return unavailable(format!(
            "the {} usable pairs form {n_blocks} blocks; at least {} are needed for an uncertainty",
            pairs.len(),
            opts.min_blocks
        ));
    }

    let residual = |p: &Pair, d: f64| p.rotation - (track.at(p.t2 - d) - track.at(p.t1 - d));
    let cost = |d: f64| {
        pairs
            .iter()
            .map(|p| huber(residual(p, d), delta))
            .sum::<f64>()
    };
    let total: Vec<f64> = (0..grid.len())
        .map(|g| block_cost.iter().map(|b| b[g]).sum())
        .collect();
    let best = argmin(&total);
    if best == 0 || best + 1 == grid.len() {
        return unavailable(format!(
            "the cost is lowest at the search bound ({:+.3} s)",
            grid[best]
        ));
    }
    let seconds = golden_section(&cost, grid[best - 1], grid[best + 1], 1e-5);

    // Replicates are independent (each block drawn from its own seeded value), so they are
    // computed on rayon's threads and kept in order: the same estimates as one by one.
    let replicates: Vec<(f64, bool)> = (0..opts.bootstrap)
        .into_par_iter()
        .map(|b| {
            let mut replicate = vec![0.0f64; grid.len()];
            for j in 0..n_blocks {
                let z = slam_core::rng::derive_seed(opts.seed, &[b as u64, j as u64]);
                let row = &block_cost[(z % n_blocks as u64) as usize];
                replicate.iter_mut().zip(row).for_each(|(v, c)| *v += c);
            }
            let k = argmin(&replicate);
            if k == 0 || k + 1 == grid.len() {
                (grid[k], true)
            } else {
                let (l, c, r) = (replicate[k - 1], replicate[k], replicate[k + 1]);
                let denom = l - 2.0 * c + r;
                let sub = if denom > 0.0 {
                    (0.5 * (l - r) / denom).clamp(-0.5, 0.5)
                } else {
                    0.0
                };
                (grid[k] + sub * opts.grid_step, false)
            }
        })
        .collect();
    let at_bound = replicates.iter().filter(|r| r.1).count();
    let estimates: Vec<f64> = replicates.iter().map(|r| r.0).collect();
    let std_error = if estimates.len() > 1 {
        let m = estimates.iter().sum::<f64>() / estimates.len() as f64;
        (estimates.iter().map(|e| (e - m).powi(2)).sum::<f64>() / (estimates.len() - 1) as f64)
            .sqrt()
    } else {
        f64::NAN
    };
    if opts.bootstrap > 1
        && (at_bound * 10 > opts.bootstrap || std_error.is_nan() || std_error > opts.max_std_error)
    {
        return unavailable(format!(
            "the minimum at {seconds:+.3} s is not well defined (bootstrap standard error {std_error:.3} s, {at_bound} of {} replicates on the search bound)",
            opts.bootstrap
        ));
    }

    let stats = |d: f64| {
        let mut abs: Vec<f64> = pairs.iter().map(|p| residual(p, d).abs()).collect();
        let rms = (abs.iter().map(|r| r * r).sum::<f64>() / abs.len() as f64).sqrt();
        abs.sort_by(f64::total_cmp);
        (rms.to_degrees(), abs[abs.len() / 2].to_degrees())
    };
    let (rms_deg, median_abs_deg) = stats(seconds);
    let (rms_deg_at_zero, median_abs_deg_at_zero) = stats(0.0);
    Ok(DelayEstimate {
        seconds,
        std_error,
        pairs_used: pairs.len(),
        rotation_pairs,
        scan_pairs,
        blocks: n_blocks,
        rms_deg,
        median_abs_deg,
        rms_deg_at_zero,
        median_abs_deg_at_zero,
    })
}

fn argmin(v: &[f64]) -> usize {
    v.iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(i, _)| i)
}

/// Minimum of `f` on `[a, b]` by golden-section search, to within `tol`.
fn golden_section(f: &dyn Fn(f64) -> f64, mut a: f64, mut b: f64, tol: f64) -> f64 {
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    while b - a > tol {
        if fc <= fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    0.5 * (a + b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::Odometry;
    use slam_core::Pose2;

    fn track(samples: &[(f64, f64)]) -> HeadingTrack {
        HeadingTrack::new(&Log {
            odometry: samples
                .iter()
                .map(|&(stamp, theta)| Odometry {
                    stamp,
                    pose: Pose2::new(0.0, 0.0, theta),
                    speed: None,
                })
                .collect(),
            ..Default::default()
        })
    }

    #[test]
    fn headings_unwrap_across_pi_and_interpolate_along_the_shorter_arc() {
        // 3.0 → −3.0 rad is a turn of +0.283 rad through π, not −6 rad.
        let t = track(&[(0.0, 3.0), (1.0, -3.0), (2.0, -2.0)]);
        let turn = 2.0 * PI - 6.0;
        assert!((t.at(1.0) - t.at(0.0) - turn).abs() < 1e-12);
        assert!((t.at(0.5) - (3.0 + 0.5 * turn)).abs() < 1e-12);
        assert!((t.at(2.0) - t.at(1.0) - 1.0).abs() < 1e-12);
        // Held outside the samples.
        assert_eq!(t.at(-1.0), t.at(0.0));
        assert_eq!(t.at(5.0), t.at(2.0));
    }

    #[test]
    fn the_grid_walk_agrees_with_interpolation() {
        let samples: Vec<(f64, f64)> = (0..40)
            .map(|i| {
                (
                    i as f64 * 0.07 + 0.01 * (i % 3) as f64,
                    (i as f64 * 0.37).sin() * 3.0,
                )
            })
            .collect();
        let t = track(&samples);
        let grid: Vec<f64> = (-50..=50).map(|i| i as f64 * 0.01).collect();
        let mut out = vec![0.0; grid.len()];
        for time in [-0.3, 0.0, 0.5, 1.234, 2.8, 3.5] {
            t.along_grid(time, &grid, &mut out);
            for (o, d) in out.iter().zip(&grid) {
                assert!((o - t.at(time - d)).abs() < 1e-12, "{time} {d}");
            }
        }
    }

    #[test]
    fn a_rotated_scan_shifts_its_histogram_by_the_rotation() {
        // A room seen from inside; the sensor turned by +7.3° sees every wall 7.3° clockwise.
        let room = |heading: f64| LaserScan {
            stamp: 0.0,
            acquired: 0.0,
            angle_min: -PI,
            angle_increment: PI / 180.0,
            range_min: 0.0,
            range_max: 30.0,
            ranges: (0..360)
                .map(|i| {
                    let a = -PI + i as f64 * PI / 180.0 + heading;
                    // Distance to the walls of a 8 m × 5 m box around (1, 0.5).
                    let (c, s) = (a.cos(), a.sin());
                    let tx = if c > 0.0 { 3.0 / c } else { -5.0 / c };
                    let ty = if s > 0.0 { 2.0 / s } else { -3.0 / s };
                    tx.min(ty) as f32
                })
                .collect(),
        };
        let opts = DelayOptions::default();
        let rot = scan_rotation(&room(0.2), &room(0.2 + 7.3f64.to_radians()), &opts).unwrap();
        assert!(
            (rot.radians.to_degrees() - 7.3).abs() < 0.05,
            "{}",
            rot.radians.to_degrees()
        );
        assert!(rot.similarity > 0.9 && !rot.at_search_bound, "{rot:?}");
    }
}
