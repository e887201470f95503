//! Poses of the scans a pipeline did not process, for the final trajectory.
//!
//! A pipeline that processes a scan only after some travel (GMapping: 1 m or 0.5 rad) leaves
//! most scans without a pose of its own. The online trajectory hangs each of them from the
//! processed scan before it by odometry: all that was known at the time. The final trajectory
//! also knows the processed scan after it, so it hangs the scan from both and blends the two
//! by how far along the interval the odometry has travelled. The correction the matcher made
//! at the later scan is thereby spread over the interval it accrued in instead of landing at
//! once. With exact odometry both hangings agree and the blend changes nothing; with odometry
//! whose error grows evenly along the interval (a scale or heading-rate bias) it is exact.

use slam_core::Pose2;

/// Odometry travel between two odometry poses: metres of translation plus radians of
/// rotation (1 m counts as 1 rad), so that a turn on the spot also advances the blend.
fn travel(a: &Pose2, b: &Pose2) -> f64 {
    let d = a.between(b);
    d.norm() + d.theta.abs()
}

/// The final pose of every scan.
///
/// `processed[k]` is scan k's pose if it was processed (scan 0 always is), `odometry[k]` the
/// odometry at scan k, in processing order. A scan between two processed scans a < k < b gets
/// `blend(P_a ⊕ (O_a⁻¹ O_k), P_b ⊕ (O_b⁻¹ O_k), w)` with `w` the odometry travel from a to k
/// over that from a to b; a scan after the last processed one is hung from it alone.
pub(crate) fn final_poses(processed: &[Option<Pose2>], odometry: &[Pose2]) -> Vec<Pose2> {
    assert_eq!(processed.len(), odometry.len());
    let n = processed.len();
    // Cumulative travel along the odometry, scan by scan.
    let mut along = Vec::with_capacity(n);
    let mut total = 0.0;
    for k in 0..n {
        if k > 0 {
            total += travel(&odometry[k - 1], &odometry[k]);
        }
        along.push(total);
    }
    let mut next: Option<usize> = None;
    let mut next_of = vec![None; n];
    for k in (0..n).rev() {
        if processed[k].is_some() {
            next = Some(k);
        }
        next_of[k] = next;
    }

    let mut poses = Vec::with_capacity(n);
    let mut previous: Option<usize> = None;
    for k in 0..n {
        if let Some(p) = processed[k] {
            previous = Some(k);
            poses.push(p);
            continue;
        }
        let a = previous.expect("scan 0 is always processed");
        let pa = processed[a].expect("a processed scan");
        let forward = pa.compose(&odometry[a].between(&odometry[k]));
        let pose = match next_of[k] {
            None => forward,
            Some(b) => {
                let pb = processed[b].expect("a processed scan");
                let backward = pb.compose(&odometry[b].between(&odometry[k]));
                let span = along[b] - along[a];
                // No travel at all over the interval: the two hangings differ only by what the
                // matcher changed while the robot stood still; split it evenly by scan count.
                let w = if span > 0.0 {
                    (along[k] - along[a]) / span
                } else {
                    (k - a) as f64 / (b - a) as f64
                };
                forward.interpolate(&backward, w)
            }
        };
        poses.push(pose);
    }
    poses
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn close(a: &Pose2, b: &Pose2, tol: f64) -> bool {
        (a.x - b.x).abs() < tol
            && (a.y - b.y).abs() < tol
            && slam_core::geometry::normalize_angle(a.theta - b.theta).abs() < tol
    }

    #[test]
    fn processed_scans_keep_their_poses() {
        let odometry: Vec<Pose2> = (0..6).map(|k| Pose2::new(k as f64, 0.0, 0.0)).collect();
        let mut processed = vec![None; 6];
        processed[0] = Some(Pose2::new(5.0, 1.0, 0.3));
        processed[3] = Some(Pose2::new(7.0, 2.0, -0.4));
        let poses = final_poses(&processed, &odometry);
        assert_eq!(poses[0], processed[0].unwrap());
        assert_eq!(poses[3], processed[3].unwrap());
    }

    #[test]
    fn consistent_corrections_give_the_odometry_hung_poses() {
        // The processed poses are the odometry moved by one rigid transform: nothing to blend.
        let map_from_odom = Pose2::new(3.0, -2.0, 1.1);
        let odometry: Vec<Pose2> = (0..9)
            .map(|k| Pose2::new(0.4 * k as f64, 0.1 * (k * k) as f64, 0.2 * k as f64))
            .collect();
        let mut processed = vec![None; 9];
        for k in [0, 4, 8] {
            processed[k] = Some(map_from_odom.compose(&odometry[k]));
        }
        let poses = final_poses(&processed, &odometry);
        for (k, p) in poses.iter().enumerate() {
            assert!(
                close(p, &map_from_odom.compose(&odometry[k]), 1e-12),
                "scan {k}"
            );
        }
    }

    #[test]
    fn an_evenly_growing_odometry_error_is_removed() {
        // Straight run along x; the odometry reads 0.9 of the true travel. Processed scans
        // carry the true poses; the blend recovers the true pose of every scan between them.
        let truth: Vec<Pose2> = (0..11).map(|k| Pose2::new(k as f64, 0.0, 0.0)).collect();
        let odometry: Vec<Pose2> = truth
            .iter()
            .map(|p| Pose2::new(0.9 * p.x, 0.0, 0.0))
            .collect();
        let mut processed = vec![None; 11];
        processed[0] = Some(truth[0]);
        processed[10] = Some(truth[10]);
        let poses = final_poses(&processed, &odometry);
        for k in 0..11 {
            assert!(
                close(&poses[k], &truth[k], 1e-12),
                "scan {k}: {:?}",
                poses[k]
            );
        }
    }

    #[test]
    fn headings_blend_along_the_shorter_arc() {
        // Turning on the spot across ±π; the later processed scan corrects the heading by
        // +0.2 rad. Halfway through the travel the blend carries half of it.
        let odometry = [
            Pose2::new(0.0, 0.0, PI - 0.1),
            Pose2::new(0.0, 0.0, -PI + 0.1),
            Pose2::new(0.0, 0.0, -PI + 0.3),
        ];
        let processed = [
            Some(odometry[0]),
            None,
            Some(Pose2::new(0.0, 0.0, -PI + 0.5)),
        ];
        let poses = final_poses(&processed, &odometry);
        assert!(
            close(&poses[1], &Pose2::new(0.0, 0.0, -PI + 0.2), 1e-12),
            "{:?}",
            poses[1]
        );
    }

    #[test]
    fn scans_after_the_last_processed_one_hang_from_it() {
        let odometry: Vec<Pose2> = (0..4).map(|k| Pose2::new(k as f64, 0.0, 0.0)).collect();
        let processed = [Some(Pose2::new(0.0, 0.0, PI / 2.0)), None, None, None];
        let poses = final_poses(&processed, &odometry);
        assert!(close(&poses[3], &Pose2::new(0.0, 3.0, PI / 2.0), 1e-12));
    }

    #[test]
    fn standing_still_splits_the_correction_by_scan_count() {
        let odometry = [Pose2::IDENTITY; 5];
        let processed = [
            Some(Pose2::IDENTITY),
            None,
            None,
            None,
            Some(Pose2::new(0.4, 0.0, 0.0)),
        ];
        let poses = final_poses(&processed, &odometry);
        assert!(close(&poses[1], &Pose2::new(0.1, 0.0, 0.0), 1e-12));
        assert!(close(&poses[3], &Pose2::new(0.3, 0.0, 0.0), 1e-12));
    }
}
