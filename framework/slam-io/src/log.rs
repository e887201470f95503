use slam_core::Pose2;

/// One laser scan as recorded. Beam `i` points at `angle_min + i * angle_increment` in the
/// laser frame. Ranges are kept exactly as in the input (including values ≥ `range_max`,
/// which mean "no return", and any inf/NaN a ROS driver wrote, see REP 117).
#[derive(Clone, Debug, PartialEq)]
pub struct LaserScan {
    /// Seconds; for the benchmark logs the CARMEN `ipc_timestamp`.
    pub stamp: f64,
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
}

impl Log {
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

    fn sample(stamp: f64, x: f64, theta: f64, speed: Option<f64>) -> Odometry {
        Odometry {
            stamp,
            pose: Pose2::new(x, 0.0, theta),
            speed,
        }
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
