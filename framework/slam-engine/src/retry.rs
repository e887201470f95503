//! Matches that started from odometry the tracker doubts are retried from other guesses, and
//! matches that score far below the run's usual are counted (and, when asked, retried).
//!
//! A scan matcher searches a window around its guess; when the guess is wrong by more than
//! the window (odometry that stalled and caught up, a jump, a turn faster than the gap between
//! scans allows), it returns the best pose it can see. The engine knows other motion guesses —
//! the constant-velocity extrapolation of the previous corrected interval, the raw odometry
//! increment, and no motion — and a retried match is matched from each of them, keeping the
//! highest score (the matcher's own score decides, as when Cartographer's or Olson's
//! correlative search scores several candidate poses). An interval whose odometry the tracker
//! doubts (`Tracker::doubts`: it
//! implies a motion the robot cannot make, e.g. a stalled odometry catching up) has all its
//! matches retried the same way, so the tracker's clamped prediction competes with the raw
//! odometry: where the odometry was right after all (logs whose stamps are delivery times
//! make plausible motion look sudden), the raw guess wins on score. A match scoring below
//! `[scan_matcher] retry_below` × the median of the recent best scores is retried too, but
//! that is off by default: choosing by score alone picked wrong poses while a fast turn was
//! half-mapped (docs/faults.md). Matches below half the usual are counted whatever the
//! setting, with the retries, those that found a better pose, those that stayed low, and the
//! doubted intervals, for `run.json`.

use std::collections::VecDeque;

use slam_core::stages::{MatchResult, MotionInput};
use slam_core::{Pose2, normalize_angle};

/// How many processed scans the usual score is taken over.
const WINDOW: usize = 50;
/// Scans before any retry: the usual score of a map of a few scans means little.
const WARM_UP: usize = 10;

/// The running usual score and the retry counts.
#[derive(Clone, Debug, Default)]
pub(crate) struct MatchHealth {
    /// Best score of each of the last [`WINDOW`] processed scans.
    recent: VecDeque<f64>,
    pub retried: u64,
    pub improved: u64,
    pub still_low: u64,
    /// Processed intervals whose odometry the tracker doubted, or that an odometry gap spans.
    pub doubted: u64,
    /// Processed intervals with an end interpolated across an odometry gap
    /// (`[scan_matcher] retry_after_odometry_gap`).
    pub gaps: u64,
    /// Final matches scoring below [`slam_core::stages::LOW_MATCH_RATIO`] of the usual.
    pub low: u64,
}

impl MatchHealth {
    /// The score below which a match is retried: `ratio` of the median of the recent best
    /// scores; `None` during the warm-up or when `ratio` is 0.
    pub fn bar(&self, ratio: f64) -> Option<f64> {
        if ratio <= 0.0 || self.recent.len() < WARM_UP {
            return None;
        }
        let mut v: Vec<f64> = self.recent.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        Some(ratio * v[v.len() / 2])
    }

    /// Records a processed scan's final matches: its best score for the usual, and how many
    /// scored low against the usual before it.
    pub fn record(&mut self, matches: &[Option<MatchResult>]) {
        if let Some(low) = self.bar(slam_core::stages::LOW_MATCH_RATIO) {
            self.low += matches.iter().flatten().filter(|m| m.score < low).count() as u64;
        }
        let best = matches
            .iter()
            .flatten()
            .map(|m| m.score)
            .filter(|s| s.is_finite())
            .max_by(f64::total_cmp);
        if let Some(s) = best {
            if self.recent.len() == WINDOW {
                self.recent.pop_front();
            }
            self.recent.push_back(s);
        }
    }

    pub fn stats(&self) -> Vec<(String, f64)> {
        vec![
            ("match_retries".into(), self.retried as f64),
            ("match_retries_improved".into(), self.improved as f64),
            ("match_retries_still_low".into(), self.still_low as f64),
            ("odometry_doubted".into(), self.doubted as f64),
            ("odometry_gaps".into(), self.gaps as f64),
            ("low_matches".into(), self.low as f64),
        ]
    }
}

/// The other guesses for a hypothesis that was at `before` at the last processed scan and
/// was predicted at `predicted`: the constant-velocity extrapolation, the raw odometry, and
/// no motion, without those that coincide with the prediction or an earlier guess.
pub(crate) fn other_guesses(motion: &MotionInput, before: &Pose2, predicted: &Pose2) -> Vec<Pose2> {
    let mut candidates = Vec::with_capacity(3);
    if let Some(cv) = slam_motion::constant_velocity(motion) {
        candidates.push(before.compose(&cv));
    }
    if motion.has_odometry && motion.odometry.is_finite() {
        candidates.push(before.compose(&motion.odometry));
    }
    candidates.push(*before);
    let mut kept: Vec<Pose2> = Vec::with_capacity(3);
    for c in candidates {
        let distinct = |p: &Pose2| {
            (c.x - p.x).hypot(c.y - p.y) > 0.01 || normalize_angle(c.theta - p.theta).abs() > 0.01
        };
        if c.is_finite() && distinct(predicted) && kept.iter().all(distinct) {
            kept.push(c);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(score: f64) -> Option<MatchResult> {
        Some(MatchResult {
            pose: Pose2::IDENTITY,
            score,
            initial_score: 0.0,
            log_likelihood: 0.0,
            evaluations: 1,
        })
    }

    #[test]
    fn the_bar_is_a_fraction_of_the_recent_median_after_the_warm_up() {
        let mut h = MatchHealth::default();
        for k in 0..WARM_UP - 1 {
            h.record(&[result(k as f64), result(100.0)]);
        }
        assert_eq!(h.bar(0.5), None, "warm-up");
        h.record(&[None, result(100.0)]);
        assert_eq!(h.bar(0.5), Some(50.0));
        assert_eq!(h.bar(0.0), None, "off");
        // The window forgets: after WINDOW scans at 10 the median is 10.
        for _ in 0..WINDOW {
            h.record(&[result(10.0)]);
        }
        assert_eq!(h.bar(0.5), Some(5.0));
        // Nothing matched, or a NaN score: not recorded.
        h.record(&[None, result(f64::NAN)]);
        assert_eq!(h.recent.len(), WINDOW);
    }

    #[test]
    fn guesses_skip_the_prediction_and_each_other() {
        let before = Pose2::new(1.0, 0.0, 0.0);
        let motion = MotionInput {
            step: 3,
            stamp: 0.0,
            dt: 0.2,
            odometry: Pose2::new(0.0, 0.0, 1.5),
            has_odometry: true,
            previous_motion: Pose2::new(0.0, 0.0, 0.35),
            previous_dt: 0.2,
        };
        let predicted = before.compose(&Pose2::new(0.0, 0.0, 0.61));
        let g = other_guesses(&motion, &before, &predicted);
        assert_eq!(g.len(), 3, "{g:?}");
        assert!((g[0].theta - 0.35).abs() < 1e-12 && (g[1].theta - 1.5).abs() < 1e-12);
        assert_eq!(g[2], before);
        // A prediction equal to the odometry drops that guess; with no motion anywhere, only
        // the prediction is left.
        let g = other_guesses(&motion, &before, &before.compose(&motion.odometry));
        assert_eq!(g.len(), 2);
        let still = MotionInput {
            odometry: Pose2::IDENTITY,
            previous_motion: Pose2::IDENTITY,
            ..motion
        };
        assert!(other_guesses(&still, &before, &before).is_empty());
    }
}
