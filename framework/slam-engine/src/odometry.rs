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
}

#[cfg(test)]
mod tests {
    use super::*;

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
