//! Point-cloud filters of Cartographer's `sensor/internal/voxel_filter.cc`.

use std::cell::RefCell;
use std::collections::HashSet;

use slam_core::ScanView;
use slam_core::rounding::floor_to_i64;

/// A 2D point in the sensor's (base) frame, metres.
pub type Point = (f64, f64);

/// The cloud Cartographer's local trajectory builder matches (`AddAccumulatedRangeData`): the
/// end points of the returns within [`min_range`, `max_range`], voxel-filtered, then
/// adaptively voxel-filtered. The matcher plugins that take these keys (`least_squares`,
/// `correlative`, `branch_and_bound`) match the same points for the same values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanCloud {
    pub min_range: f64,
    pub max_range: f64,
    pub voxel_filter_size: f64,
    pub adaptive: AdaptiveVoxel,
}

impl ScanCloud {
    /// The filtered cloud of a scan, in the base frame.
    pub fn points(&self, scan: &ScanView<'_>) -> Vec<Point> {
        let raw: Vec<Point> = scan
            .hits()
            .filter(|b| (b.range as f64) >= self.min_range && (b.range as f64) <= self.max_range)
            .map(|b| {
                let (x, y) = scan.end_point(b);
                (x as f64, y as f64)
            })
            .collect();
        adaptive_voxel_filter(&voxel_filter(&raw, self.voxel_filter_size), &self.adaptive)
    }
}

/// The points of a cloud handed to a matcher (`ScanMatcher::match_cloud`), as the
/// algorithms here take them.
pub fn cloud_points(cloud: &[slam_core::stages::CloudPoint]) -> Vec<Point> {
    cloud.iter().map(|p| (p.x, p.y)).collect()
}

/// Keeps the first point of every `size`-sided voxel, in input order.
pub fn voxel_filter(points: &[Point], size: f64) -> Vec<Point> {
    if size <= 0.0 {
        return points.to_vec();
    }
    SEEN.with_borrow_mut(|seen| {
        seen.clear();
        seen.reserve(points.len());
        points
            .iter()
            .copied()
            .filter(|&(x, y)| seen.insert((floor_to_i64(x / size), floor_to_i64(y / size))))
            .collect()
    })
}

/// The voxels a filter has seen. Which points are kept depends only on the set's contents, so
/// the hasher is free: foldhash's, seeded by a constant, instead of the standard SipHash (the
/// hashing was a third of the filters' time), and one set per thread, cleared between calls
/// (the adaptive filter runs up to a dozen filters per scan).
type VoxelSet = HashSet<(i64, i64), foldhash::fast::FixedState>;

thread_local! {
    static SEEN: RefCell<VoxelSet> =
        const { RefCell::new(VoxelSet::with_hasher(foldhash::fast::FixedState::with_seed(0))) };
}

/// Parameters of the adaptive voxel filter (`AdaptiveVoxelFilterOptions`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdaptiveVoxel {
    pub max_length: f64,
    pub min_num_points: usize,
    pub max_range: f64,
}

/// Cartographer's `AdaptiveVoxelFilter`: points within `max_range`, voxel-filtered with the
/// largest edge (at most `max_length`, found by halving then bisecting to 10 %) that still
/// leaves `min_num_points`; clouds already that small are kept whole.
pub fn adaptive_voxel_filter(points: &[Point], o: &AdaptiveVoxel) -> Vec<Point> {
    let cloud: Vec<Point> = points
        .iter()
        .copied()
        .filter(|p| p.0.hypot(p.1) <= o.max_range)
        .collect();
    if cloud.len() <= o.min_num_points {
        return cloud;
    }
    let mut result = voxel_filter(&cloud, o.max_length);
    if result.len() >= o.min_num_points {
        return result;
    }
    let mut high = o.max_length;
    while high > 1e-2 * o.max_length {
        let mut low = high / 2.0;
        result = voxel_filter(&cloud, low);
        if result.len() >= o.min_num_points {
            while (high - low) / low > 1e-1 {
                let mid = (low + high) / 2.0;
                let candidate = voxel_filter(&cloud, mid);
                if candidate.len() >= o.min_num_points {
                    low = mid;
                    result = candidate;
                } else {
                    high = mid;
                }
            }
            return result;
        }
        high /= 2.0;
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn voxel_keeps_first_point_per_voxel() {
        let pts = [(0.01, 0.01), (0.02, 0.02), (0.3, 0.0), (-0.01, 0.0)];
        assert_eq!(
            voxel_filter(&pts, 0.1),
            vec![(0.01, 0.01), (0.3, 0.0), (-0.01, 0.0)]
        );
    }

    #[test]
    fn adaptive_filter_reaches_min_points_with_coarsest_edge() {
        let pts: Vec<Point> = (0..1000)
            .map(|i| (i as f64 * 0.01, (i % 10) as f64 * 0.01))
            .collect();
        let o = AdaptiveVoxel {
            max_length: 0.5,
            min_num_points: 200,
            max_range: 50.0,
        };
        let out = adaptive_voxel_filter(&pts, &o);
        assert!(out.len() >= 200 && out.len() < 1000, "{}", out.len());
        let small = &pts[..150];
        assert_eq!(adaptive_voxel_filter(small, &o).len(), 150);
        let far = [(60.0, 0.0), (1.0, 0.0)];
        assert_eq!(adaptive_voxel_filter(&far, &o), vec![(1.0, 0.0)]);
    }

    #[test]
    fn the_filter_keeps_the_points_of_a_plain_set_and_floor() {
        let plain = |points: &[Point], size: f64| -> Vec<Point> {
            let mut seen = std::collections::HashSet::new();
            points
                .iter()
                .copied()
                .filter(|&(x, y)| {
                    seen.insert(((x / size).floor() as i64, (y / size).floor() as i64))
                })
                .collect()
        };
        let mut next = crate::test_grids::unit_values(0x2545_f491_4f6c_dd1d);
        for trial in 0..300 {
            let n = trial * 7 % 900;
            let mut pts: Vec<Point> = (0..n)
                .map(|_| ((next() - 0.5) * 60.0, (next() - 0.5) * 60.0))
                .collect();
            // Voxel edges exactly, far and non-finite coordinates.
            pts.extend([
                (0.05, -0.05),
                (-0.025, 0.0),
                (1e300, -1e300),
                (f64::NAN, 1.0),
                (f64::INFINITY, 0.0),
            ]);
            for size in [0.025, 0.05, 0.5, 0.37] {
                let bits = |v: Vec<Point>| -> Vec<(u64, u64)> {
                    v.iter().map(|p| (p.0.to_bits(), p.1.to_bits())).collect()
                };
                assert_eq!(
                    bits(voxel_filter(&pts, size)),
                    bits(plain(&pts, size)),
                    "trial {trial}, {size}"
                );
            }
        }
    }
}
