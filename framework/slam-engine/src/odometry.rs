//! Odometry at scan times.

use slam_core::Pose2;
use slam_io::Odometry;

/// Odometry poses, interpolated at any stamp.
pub struct OdometryTrack<'a> {
    samples: &'a [Odometry],
}

impl<'a> OdometryTrack<'a> {
    pub fn new(samples: &'a [Odometry]) -> Self {
        OdometryTrack { samples }
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The odometry pose at `stamp`: linear interpolation between the neighbouring samples
    /// (heading along the shorter arc), held constant before the first and after the last.
    pub fn at(&self, stamp: f64) -> Option<Pose2> {
        let s = self.samples;
        let first = s.first()?;
        let last = s.last()?;
        if stamp <= first.stamp {
            return Some(first.pose);
        }
        if stamp >= last.stamp {
            return Some(last.pose);
        }
        let i = s.partition_point(|o| o.stamp <= stamp);
        let (a, b) = (&s[i - 1], &s[i]);
        let span = b.stamp - a.stamp;
        let t = if span > 0.0 {
            (stamp - a.stamp) / span
        } else {
            0.0
        };
        Some(a.pose.interpolate(&b.pose, t))
    }

    /// The samples [`OdometryTrack::at`] interpolates between at `stamp`: the seconds between
    /// them and the motion from one to the other. `None` at a sample and outside the track
    /// (held there, not interpolated).
    pub fn bracket(&self, stamp: f64) -> Option<(f64, Pose2)> {
        let s = self.samples;
        let (first, last) = (s.first()?, s.last()?);
        if stamp <= first.stamp || stamp >= last.stamp {
            return None;
        }
        let i = s.partition_point(|o| o.stamp <= stamp);
        let (a, b) = (&s[i - 1], &s[i]);
        if a.stamp == stamp {
            return None;
        }
        Some((b.stamp - a.stamp, a.pose.between(&b.pose)))
    }

    /// Whether the pose at `stamp` is interpolated across more than `max_gap` seconds without
    /// odometry during which the robot moved more than `min_motion` (m or rad). Linear
    /// interpolation is off by at most about the motion across the gap, so a gap the robot
    /// stood or barely moved through (most of Intel's, where odometry comes in bursts) is
    /// harmless.
    pub fn interpolated_across_gap(&self, stamp: f64, max_gap: f64, min_motion: f64) -> bool {
        self.bracket(stamp).is_some_and(|(span, motion)| {
            span > max_gap && (motion.norm() > min_motion || motion.theta.abs() > min_motion)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gap_counts_when_the_robot_moved_across_it() {
        let at = |stamp: f64, theta: f64| Odometry {
            stamp,
            pose: Pose2::new(0.0, 0.0, theta),
            speed: None,
        };
        // 0.1 s apart, then a 2-s gap turning 1 rad, then a 2-s gap standing still.
        let s = [at(1.0, 0.0), at(1.1, 0.0), at(3.1, 1.0), at(5.1, 1.0)];
        let track = OdometryTrack::new(&s);
        let span = |t: f64| track.bracket(t).map(|(span, _)| span);
        assert_eq!(span(0.5), None, "before the track: held");
        assert_eq!(span(1.1), None, "at a sample");
        assert!((span(1.05).unwrap() - 0.1).abs() < 1e-12);
        assert!((span(2.0).unwrap() - 2.0).abs() < 1e-12, "across the gap");
        assert_eq!(span(6.0), None, "after the track: held");
        assert!(OdometryTrack::new(&[]).bracket(1.0).is_none());
        assert!(track.interpolated_across_gap(2.0, 1.0, 0.1), "turned 1 rad");
        assert!(!track.interpolated_across_gap(4.0, 1.0, 0.1), "stood still");
        assert!(!track.interpolated_across_gap(1.05, 1.0, 0.1), "no gap");
        assert!(
            !track.interpolated_across_gap(2.0, 2.5, 0.1),
            "shorter than asked"
        );
    }

    #[test]
    fn interpolates_and_clamps() {
        let s = [
            Odometry {
                stamp: 1.0,
                pose: Pose2::new(0.0, 0.0, 0.0),
                speed: None,
            },
            Odometry {
                stamp: 2.0,
                pose: Pose2::new(1.0, 2.0, 0.5),
                speed: None,
            },
        ];
        let t = OdometryTrack::new(&s);
        assert_eq!(t.at(0.0), Some(s[0].pose));
        assert_eq!(t.at(5.0), Some(s[1].pose));
        let m = t.at(1.5).unwrap();
        assert!(
            (m.x - 0.5).abs() < 1e-12
                && (m.y - 1.0).abs() < 1e-12
                && (m.theta - 0.25).abs() < 1e-12
        );
        assert_eq!(OdometryTrack::new(&[]).at(1.0), None);
    }
}
