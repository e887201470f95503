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
