//! Constructed pose graphs with a known structure, for the tests and benchmarks of optimizer
//! plugins: a ring whose start winds once more than its measurements, the standard local
//! minimum of planar pose-graph optimisation.

use slam_core::stages::{GraphEdge, PoseGraph, RobustKernel};
use slam_core::{Pose2, normalize_angle};

/// A ring of `n` poses on the unit circle (node 0 fixed) and a poor start for it.
///
/// Consecutive nodes are joined by odometry with scale errors of up to ±5 % in x; with
/// `chord > 0`, every `chord`-th node is also joined to the node opposite it; with
/// `heading_noise`, every heading measurement is off by up to ±0.01 rad. Information
/// diag(1, 1, 100) (SE-Sync's κ = 100, τ = 1). The graph's poses are the true ones; the
/// returned start adds one extra winding to the headings (node i turned by i·2π/n), which
/// a local solver does not unwind.
pub fn winding_ring(n: usize, chord: usize, heading_noise: bool) -> (PoseGraph, Vec<Pose2>) {
    let step = std::f64::consts::TAU / n as f64;
    let truth: Vec<Pose2> = (0..n)
        .map(|i| {
            let a = i as f64 * step;
            Pose2::new(
                a.cos(),
                a.sin(),
                normalize_angle(a + std::f64::consts::FRAC_PI_2),
            )
        })
        .collect();
    let mut pairs: Vec<(usize, usize)> = (0..n).map(|i| (i, (i + 1) % n)).collect();
    if chord > 0 {
        pairs.extend((0..n).step_by(chord).map(|i| (i, (i + n / 2) % n)));
    }
    let edges: Vec<GraphEdge> = pairs
        .iter()
        .enumerate()
        .map(|(k, &(i, j))| {
            let mut z = truth[i].between(&truth[j]);
            z.x *= 1.0 + 0.1 * ((k * 37 % 11) as f64 / 11.0 - 0.5);
            if heading_noise {
                z.theta += 0.02 * ((k * 53 % 7) as f64 / 7.0 - 0.5);
            }
            GraphEdge {
                from: i as u32,
                to: j as u32,
                measurement: z,
                information: [1.0, 0.0, 0.0, 1.0, 0.0, 100.0],
                robust: RobustKernel::None,
            }
        })
        .collect();
    let wound: Vec<Pose2> = truth
        .iter()
        .enumerate()
        .map(|(i, p)| Pose2::new(p.x, p.y, normalize_angle(p.theta + i as f64 * step)))
        .collect();
    let mut fixed = vec![false; n];
    fixed[0] = true;
    (
        PoseGraph {
            poses: truth,
            fixed,
            edges,
        },
        wound,
    )
}
