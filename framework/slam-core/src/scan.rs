//! Scans as the stages see them: beams in the robot base frame, already classified.

use abi_stable::{StableAbi, std_types::RSlice};

use crate::Pose2;

/// One usable beam. Its end point in the base frame is `origin + range · (dir_x, dir_y)`.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct Beam {
    /// Unit direction in the robot base frame (the laser's mounting yaw is applied).
    pub dir_x: f32,
    pub dir_y: f32,
    /// Metres. For a no-return beam this is the scan's `range_max`: the ray is known free
    /// up to there, but nothing was hit.
    pub range: f32,
    /// True when the beam hit an obstacle at `range`.
    pub hit: bool,
}

/// A scan ready for matching and insertion. Beams that were invalid (NaN, below
/// `range_min`, negative) are already dropped; the engine counts them.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug)]
pub struct ScanView<'a> {
    pub stamp: f64,
    /// Index of the scan in the input log.
    pub index: u64,
    /// Laser position in the robot base frame.
    pub origin_x: f32,
    pub origin_y: f32,
    pub range_max: f32,
    pub beams: RSlice<'a, Beam>,
}

impl<'a> ScanView<'a> {
    pub fn beams(&self) -> &'a [Beam] {
        self.beams.as_slice()
    }

    /// Beams that hit something.
    pub fn hits(&self) -> impl Iterator<Item = &'a Beam> + 'a {
        self.beams.as_slice().iter().filter(|b| b.hit)
    }

    /// The laser origin in the world, for a robot at `pose`.
    #[inline]
    pub fn origin_in_world(&self, pose: &Pose2) -> (f64, f64) {
        pose.transform_point(self.origin_x as f64, self.origin_y as f64)
    }

    /// End point of a beam in the base frame.
    #[inline]
    pub fn end_point(&self, b: &Beam) -> (f32, f32) {
        (
            self.origin_x + b.range * b.dir_x,
            self.origin_y + b.range * b.dir_y,
        )
    }
}

/// An owned scan, from which views are taken.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scan {
    pub stamp: f64,
    pub index: u64,
    pub origin_x: f32,
    pub origin_y: f32,
    pub range_max: f32,
    pub beams: Vec<Beam>,
}

/// How many raw readings of a scan fell into each class.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BeamCounts {
    pub hits: usize,
    pub no_returns: usize,
    pub invalid: usize,
}

impl Scan {
    pub fn view(&self) -> ScanView<'_> {
        ScanView {
            stamp: self.stamp,
            index: self.index,
            origin_x: self.origin_x,
            origin_y: self.origin_y,
            range_max: self.range_max,
            beams: RSlice::from_slice(&self.beams),
        }
    }

    /// Builds a scan from raw readings of a laser mounted at `laser_offset` on the base.
    ///
    /// A reading is a hit when `range_min ≤ r < range_max` and finite; a no-return when
    /// `r ≥ range_max` or `+inf` (REP 117; the benchmark logs store no-returns as values
    /// above `range_max`); anything else (NaN, −inf, below `range_min`) is invalid and dropped.
    #[allow(clippy::too_many_arguments)]
    pub fn from_readings(
        stamp: f64,
        index: u64,
        laser_offset: &Pose2,
        angle_min: f64,
        angle_increment: f64,
        range_min: f32,
        range_max: f32,
        ranges: &[f32],
    ) -> (Scan, BeamCounts) {
        let mut counts = BeamCounts::default();
        let mut beams = Vec::with_capacity(ranges.len());
        for (i, &r) in ranges.iter().enumerate() {
            let hit = if r.is_nan() || r < range_min.max(0.0) {
                counts.invalid += 1;
                continue;
            } else if r >= range_max {
                counts.no_returns += 1;
                false
            } else {
                counts.hits += 1;
                true
            };
            let a = laser_offset.theta + angle_min + i as f64 * angle_increment;
            let (s, c) = a.sin_cos();
            beams.push(Beam {
                dir_x: c as f32,
                dir_y: s as f32,
                range: if hit { r } else { range_max },
                hit,
            });
        }
        let scan = Scan {
            stamp,
            index,
            origin_x: laser_offset.x as f32,
            origin_y: laser_offset.y as f32,
            range_max,
            beams,
        };
        (scan, counts)
    }
}

impl Scan {
    /// A scan whose hits end at `points` (base frame, laser at the origin): how a matcher
    /// that only reads scans is handed a cloud ([`crate::stages::ScanMatcher::match_cloud`]).
    /// Directions and ranges are f32, so end points round to f32; a point at the origin has no
    /// direction and is dropped.
    pub fn from_points(points: &[crate::stages::CloudPoint]) -> Scan {
        let beams: Vec<Beam> = points
            .iter()
            .filter_map(|p| {
                let r = p.x.hypot(p.y);
                (r > 0.0 && r.is_finite()).then(|| Beam {
                    dir_x: (p.x / r) as f32,
                    dir_y: (p.y / r) as f32,
                    range: r as f32,
                    hit: true,
                })
            })
            .collect();
        let range_max = beams.iter().map(|b| b.range).fold(0.0f32, f32::max);
        Scan {
            range_max: range_max.next_up(),
            beams,
            ..Scan::default()
        }
    }
}

/// The range cap of a run when its pipeline sets none, metres: the reach of the SICK LMS
/// lasers of the benchmark logs (`range_max` 80 m), the longest of the scanners the project
/// reads (Hokuyos reach 30 m). Every stage sees ranges within the cap, so a reading or a
/// declared `range_max` of 1e30 m costs no more than one of 80 m.
pub const MAX_RANGE_DEFAULT: f64 = 80.0;

impl Scan {
    /// Applies the run's range cap `max_range` (metres, finite and positive): the scan's
    /// `range_max` becomes `min(range_max, max_range)` (just `max_range` when the declared one
    /// is not a positive finite number), a hit at or beyond it becomes a no-return, and every
    /// no-return ray ends there, as for a reading at `range_max`. Returns how many hits became
    /// no-returns. A scan whose readings and `range_max` lie within the cap is unchanged.
    pub fn limit_range(&mut self, max_range: f32) -> usize {
        debug_assert!(max_range.is_finite() && max_range > 0.0);
        let cap = if self.range_max.is_finite() && self.range_max > 0.0 {
            self.range_max.min(max_range)
        } else {
            max_range
        };
        self.range_max = cap;
        let mut capped = 0;
        for b in &mut self.beams {
            // NaN ranges (a hand-built scan) are capped too.
            if b.hit && (b.range >= cap || b.range.is_nan()) {
                b.hit = false;
                capped += 1;
            }
            if !b.hit {
                b.range = cap;
            }
        }
        capped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn readings_are_classified_per_rep117() {
        let ranges = [
            1.0,
            f32::NAN,
            50.0,
            60.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.001,
        ];
        let off = Pose2::new(0.1, 0.0, 0.0);
        let (scan, counts) = Scan::from_readings(1.0, 3, &off, -0.5, 0.1, 0.01, 50.0, &ranges);
        assert_eq!(
            counts,
            BeamCounts {
                hits: 1,
                no_returns: 3,
                invalid: 3
            }
        );
        assert_eq!(scan.beams.len(), 4);
        assert!(scan.beams[0].hit);
        assert!(scan.beams[1..].iter().all(|b| !b.hit && b.range == 50.0));
        let (x, y) = scan.view().end_point(&scan.beams[0]);
        assert!((x - (0.1 + (-0.5f32).cos())).abs() < 1e-6 && (y - (-0.5f32).sin()).abs() < 1e-6);
    }

    #[test]
    fn the_range_cap_turns_far_hits_into_no_returns_and_bounds_range_max() {
        let ranges = [1.0, 1e6, 1e30, f32::INFINITY, -3.0, f32::NAN, 79.0];
        let off = Pose2::new(0.0, 0.0, 0.0);
        let (mut scan, counts) = Scan::from_readings(0.0, 0, &off, 0.0, 0.1, 0.0, 1e7, &ranges);
        assert_eq!((counts.hits, counts.no_returns, counts.invalid), (3, 2, 2));
        assert_eq!(scan.limit_range(80.0), 1);
        assert_eq!(scan.range_max, 80.0);
        let hits: Vec<f32> = scan.view().hits().map(|b| b.range).collect();
        assert_eq!(hits, vec![1.0, 79.0]);
        assert!(
            scan.beams.iter().all(|b| b.range <= 80.0),
            "{:?}",
            scan.beams
        );
        // A non-finite or negative declared range_max gives way to the cap.
        for bad in [f32::NAN, f32::INFINITY, -1.0] {
            let (mut s, _) = Scan::from_readings(0.0, 0, &off, 0.0, 0.1, 0.0, bad, &[2.0, 5e5]);
            s.limit_range(30.0);
            assert_eq!(s.range_max, 30.0, "{bad}");
            assert!(
                s.beams
                    .iter()
                    .all(|b| b.range.is_finite() && (0.0..=30.0).contains(&b.range))
            );
        }
        // A scan within the cap is left as it is.
        let (orig, _) = Scan::from_readings(0.0, 0, &off, 0.0, 0.1, 0.0, 50.0, &[1.0, 60.0, 49.9]);
        let mut same = orig.clone();
        assert_eq!(same.limit_range(80.0), 0);
        assert_eq!(same, orig);
    }
}
