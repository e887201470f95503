//! Robust back ends for graphs with wrong loop closures: M-estimator kernels chosen by name,
//! graduated non-convexity around any optimizer, a seeded outlier injector and the error
//! measure of the outlier benchmark.
//!
//! * **Kernels** ([`Kernel`]): `huber[:c]`, `cauchy[:c]` set [`RobustKernel`] on the chosen
//!   edges, and the optimizer runs IRLS on them (`sparse_pose_adjustment` scales each edge's
//!   information by ρ'(s)). Scales are on the whitened residual norm; the defaults are the
//!   95 %-efficiency constants of each M-estimator for a unit Gaussian (Huber 1.345, Cauchy
//!   2.3849). Started from odometry with many wrong closures these converge to whatever basin
//!   the start lies in.
//! * **GNC-TLS** ([`gnc_tls`], `gnc[:c̄]`): graduated non-convexity with the truncated least
//!   squares cost `min(s, c̄²)` (Yang, Antonante, Tzoumas, Carlone, "Graduated Non-Convexity for
//!   Robust Spatial Perception", RA-L 2020, Algorithm 1 with the TLS weights of its Prop. 4).
//!   Each outer iteration solves the weighted least-squares problem with the wrapped optimizer
//!   (edge information scaled by wₖ, warm-started from the previous poses), then updates the
//!   weights in closed form for the current μ: wₖ = 1 if sₖ ≤ μ/(μ+1)·c̄², 0 if
//!   sₖ ≥ (μ+1)/μ·c̄², else c̄/√sₖ·√(μ(μ+1)) − μ; μ₀ = c̄²/(2 max sₖ − c̄²), μ ← 1.4μ. It stops
//!   when the weights are binary (Σ wₖ(1 − wₖ) < 1e-6·count) and agree with the truncated
//!   cost's own rule at the new poses (kept ⇔ sₖ ≤ c̄²), or after `max_iterations`.
//!   Deviation: the paper stops at binary weights alone; on intel with 5 % wrong closures that
//!   froze 16 good closures as outliers at μ = 0.33 (their residuals were still large), and
//!   the result was 3 m off; with the agreement test they return as μ grows.
//!   Deviation: a final solve with the binary weights (inliers 1, outliers 0), so the result is
//!   the least-squares optimum of the inlier subgraph, which the certificate can then check.
//!   Only the candidate edges (loop closures) are weighted; odometry is trusted, as in the
//!   paper's pose-graph experiments.
//!   Deviation: the first solve is Cauchy IRLS (scale 1 on the whitened norm) on the
//!   candidates rather than least squares, so the weights start from residuals that the
//!   wrong closures have not spread over the whole graph. From the least-squares start, GNC
//!   on intel with 5 % wrong closures (seed 1) rejected a consistent cluster of 16 good
//!   closures (nodes 300–305 ↔ 635–660) with the 126 wrong ones and ended 3.1 m RMS from the
//!   clean optimum (2.4–4.1 m for c̄ = 1, 2, 6); from the Cauchy start it keeps exactly the
//!   good closures (0.000 m).
//! * **Loop closures** ([`loop_closures`]): in a file, an edge between nodes whose indices
//!   differ by more than one; in a pipeline's graph, an edge the front end gave a kernel.
//! * **Outliers** ([`inject_outliers`]): a seeded (SplitMix64) number of random edges between
//!   two nodes at least two apart, with a relative pose uniform in ±10 m, ±π and the
//!   information of a random existing loop closure (of a random edge if there is none).

use slam_core::pose_graph::{edge_error, whitened_sq};
use slam_core::stages::{GraphEdge, OptimizeReport, Optimizer, PoseGraph, RobustKernel};
use slam_core::{Pose2, Result, SlamError, normalize_angle};

/// A robust treatment of the candidate edges.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kernel {
    None,
    Huber(f64),
    Cauchy(f64),
    /// GNC with the truncated least-squares cost, threshold c̄ on the whitened norm.
    Gnc(f64),
}

/// √χ²₃(0.99): the whitened-norm threshold GNC-TLS uses by default.
pub const GNC_DEFAULT_THRESHOLD: f64 = 3.368;

impl Kernel {
    /// `none`, `huber[:c]`, `cauchy[:c]`, `gnc[:c]`.
    pub fn parse(s: &str) -> Result<Kernel> {
        let (name, scale) = match s.split_once(':') {
            Some((n, v)) => (n, Some(v)),
            None => (s, None),
        };
        let value = |default: f64| -> Result<f64> {
            let Some(v) = scale else { return Ok(default) };
            match v.trim().parse::<f64>() {
                Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
                _ => Err(SlamError::new(format!(
                    "kernel `{s}`: the scale `{v}` is not a positive number"
                ))),
            }
        };
        match name.trim() {
            "none" if scale.is_none() => Ok(Kernel::None),
            "huber" => Ok(Kernel::Huber(value(1.345)?)),
            "cauchy" => Ok(Kernel::Cauchy(value(2.3849)?)),
            "gnc" => Ok(Kernel::Gnc(value(GNC_DEFAULT_THRESHOLD)?)),
            _ => Err(SlamError::new(format!(
                "unknown kernel `{s}` (none, huber[:c], cauchy[:c], gnc[:c]; c on the whitened residual norm)"
            ))),
        }
    }

    /// The per-edge kernel of an M-estimator (`None` for `none` and GNC).
    pub fn edge_kernel(&self) -> Option<RobustKernel> {
        match *self {
            Kernel::Huber(c) => Some(RobustKernel::Huber(c)),
            Kernel::Cauchy(c) => Some(RobustKernel::Cauchy(c)),
            Kernel::None | Kernel::Gnc(_) => None,
        }
    }
}

/// Which edges of a file's graph are loop closures: nodes more than one index apart.
pub fn loop_closures(edges: &[GraphEdge]) -> Vec<bool> {
    edges.iter().map(|e| e.from.abs_diff(e.to) > 1).collect()
}

/// What GNC decided and how long it took.
#[derive(Clone, Debug, PartialEq)]
pub struct GncReport {
    /// Final weight per edge (1 for edges that are not candidates).
    pub weights: Vec<f64>,
    /// Candidates kept (weight 1 in the final solve); non-candidates are always kept.
    pub inliers: Vec<bool>,
    /// Outer (weight-update) iterations.
    pub iterations: u32,
    /// Optimizer iterations summed over all solves.
    pub inner_iterations: u32,
    /// μ at the end.
    pub mu: f64,
}

/// Settings of [`gnc_tls`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GncSettings {
    /// c̄, on the whitened residual norm.
    pub threshold: f64,
    /// μ's growth per outer iteration (the paper's 1.4).
    pub mu_factor: f64,
    pub max_iterations: u32,
    /// First solve: Cauchy IRLS with this scale on the candidates instead of least squares
    /// (`None`: least squares, the paper's start). Default 1.
    pub cauchy_start: Option<f64>,
}

impl Default for GncSettings {
    fn default() -> Self {
        GncSettings {
            threshold: GNC_DEFAULT_THRESHOLD,
            mu_factor: 1.4,
            max_iterations: 1000,
            cauchy_start: Some(1.0),
        }
    }
}

fn weighted(graph: &PoseGraph, weights: &[f64], poses: &[Pose2]) -> PoseGraph {
    let mut g = graph.clone();
    g.poses = poses.to_vec();
    for (e, &w) in g.edges.iter_mut().zip(weights) {
        e.information = e.information.map(|v| v * w);
    }
    g
}

/// Squared whitened residuals (angle heading error, the graph's own information).
fn residuals(poses: &[Pose2], edges: &[GraphEdge]) -> Result<Vec<f64>> {
    edges
        .iter()
        .map(|e| Ok(whitened_sq(&edge_error(poses, e)?, &e.information)))
        .collect()
}

/// GNC-TLS (see the module docs) with `optimizer` as the weighted least-squares solver, on
/// `graph` from its poses; `candidates[k]` says whether edge k may be rejected. The report's
/// poses are the final binary-weight solve's, its costs those of the graph without weights
/// (outliers included), its iterations the sum over all solves.
pub fn gnc_tls(
    optimizer: &mut dyn Optimizer,
    graph: &PoseGraph,
    candidates: &[bool],
    settings: &GncSettings,
) -> Result<(OptimizeReport, GncReport)> {
    let m = graph.edges.len();
    if candidates.len() != m {
        return Err(SlamError::new(format!(
            "GNC: {} candidate flags for {m} edges",
            candidates.len()
        )));
    }
    let c = settings.threshold;
    if !(c.is_finite() && c > 0.0) {
        return Err(SlamError::new(format!(
            "GNC: threshold {c} is not a positive number"
        )));
    }
    if !(settings.mu_factor.is_finite() && settings.mu_factor > 1.0) {
        return Err(SlamError::new(format!(
            "GNC: μ factor {} is not above 1",
            settings.mu_factor
        )));
    }
    let c2 = c * c;
    let first = match settings.cauchy_start {
        None => optimizer.optimize(&weighted(graph, &vec![1.0; m], &graph.poses).view())?,
        Some(c0) => {
            let mut g = graph.clone();
            for (e, &k) in g.edges.iter_mut().zip(candidates) {
                if k {
                    e.robust = RobustKernel::Cauchy(c0);
                }
            }
            optimizer.optimize(&g.view())?
        }
    };
    let mut inner = first.iterations;
    let mut poses = first.poses;
    let mut weights = vec![1.0; m];
    let s = residuals(&poses, &graph.edges)?;
    let s_max = s
        .iter()
        .zip(candidates)
        .filter(|(_, c)| **c)
        .map(|(v, _)| *v)
        .fold(0.0, f64::max);
    let mut iterations = 0;
    let mut mu = if s_max > c2 {
        c2 / (2.0 * s_max - c2)
    } else {
        f64::INFINITY
    };
    let count = candidates.iter().filter(|c| **c).count().max(1) as f64;
    if mu.is_finite() {
        let mut s = s;
        loop {
            for k in 0..m {
                if !candidates[k] {
                    continue;
                }
                weights[k] = if s[k] <= mu / (mu + 1.0) * c2 {
                    1.0
                } else if s[k] >= (mu + 1.0) / mu * c2 {
                    0.0
                } else {
                    c / s[k].sqrt() * (mu * (mu + 1.0)).sqrt() - mu
                };
            }
            iterations += 1;
            let r = optimizer.optimize(&weighted(graph, &weights, &poses).view())?;
            inner += r.iterations;
            poses = r.poses;
            s = residuals(&poses, &graph.edges)?;
            let fuzzy: f64 = weights.iter().map(|w| w * (1.0 - w)).sum();
            // Binary weights are final only when they are the truncated cost's own decision
            // at the new poses (kept ⇔ s ≤ c̄²); before that, rejected edges whose residual the
            // other edges have since reduced get the chance to return as μ grows.
            let consistent = (0..m).all(|k| !candidates[k] || (weights[k] > 0.5) == (s[k] <= c2));
            if (fuzzy < 1e-6 * count && consistent) || iterations >= settings.max_iterations {
                break;
            }
            mu *= settings.mu_factor;
        }
    }
    let inliers: Vec<bool> = weights
        .iter()
        .zip(candidates)
        .map(|(w, c)| !c || *w > 0.5)
        .collect();
    let binary: Vec<f64> = inliers.iter().map(|&k| if k { 1.0 } else { 0.0 }).collect();
    let r = optimizer.optimize(&weighted(graph, &binary, &poses).view())?;
    inner += r.iterations;
    let plain =
        |p: &[Pose2]| -> Result<f64> { Ok(0.5 * residuals(p, &graph.edges)?.iter().sum::<f64>()) };
    let report = OptimizeReport {
        initial_cost: plain(&graph.poses)?,
        final_cost: plain(&r.poses)?,
        poses: r.poses,
        iterations: inner,
        converged: r.converged,
    };
    Ok((
        report,
        GncReport {
            weights,
            inliers,
            iterations,
            inner_iterations: inner,
            mu,
        },
    ))
}

/// SplitMix64 (Steele, Lea, Flood 2014): a small, fixed generator, so a seed gives the same
/// outliers on every platform and version.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in 0..n.
    fn below(&mut self, n: usize) -> usize {
        (self.unit() * n as f64) as usize % n
    }
}

/// `graph` with `round(fraction · edges)` random wrong loop closures appended (see the module
/// docs); the flags say which edges were added.
pub fn inject_outliers(
    graph: &PoseGraph,
    fraction: f64,
    seed: u64,
) -> Result<(PoseGraph, Vec<bool>)> {
    if !(fraction.is_finite() && (0.0..=1.0).contains(&fraction)) {
        return Err(SlamError::new(format!(
            "outlier fraction {fraction} is not in [0, 1]"
        )));
    }
    let n = graph.poses.len();
    let count = (fraction * graph.edges.len() as f64).round() as usize;
    if count > 0 && n < 3 {
        return Err(SlamError::new(format!(
            "cannot add wrong loop closures to a graph of {n} nodes (they join nodes two or more apart)"
        )));
    }
    let closures: Vec<&GraphEdge> = graph
        .edges
        .iter()
        .zip(loop_closures(&graph.edges))
        .filter(|(_, c)| *c)
        .map(|(e, _)| e)
        .collect();
    let pool: Vec<&GraphEdge> = if closures.is_empty() {
        graph.edges.iter().collect()
    } else {
        closures
    };
    if count > 0 && pool.is_empty() {
        return Err(SlamError::new(
            "cannot add wrong loop closures to a graph without edges (no information to copy)",
        ));
    }
    let mut rng = SplitMix64(seed);
    let mut out = graph.clone();
    let mut added = vec![false; graph.edges.len()];
    for _ in 0..count {
        let (i, j) = loop {
            let (a, b) = (rng.below(n), rng.below(n));
            if a.abs_diff(b) > 1 {
                break (a.min(b), a.max(b));
            }
        };
        let measurement = Pose2::new(
            20.0 * rng.unit() - 10.0,
            20.0 * rng.unit() - 10.0,
            normalize_angle(std::f64::consts::TAU * rng.unit() - std::f64::consts::PI),
        );
        let information = pool[rng.below(pool.len())].information;
        out.edges.push(GraphEdge {
            from: i as u32,
            to: j as u32,
            measurement,
            information,
            robust: RobustKernel::None,
        });
        added.push(true);
    }
    Ok((out, added))
}

/// RMS of the position differences between two pose sets of the same graph, both in the
/// gauge of its fixed node (no alignment).
pub fn rms_position_error(a: &[Pose2], b: &[Pose2]) -> f64 {
    let n = a.len().min(b.len()).max(1);
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| (p.x - q.x).powi(2) + (p.y - q.y).powi(2))
        .sum();
    (sum / n as f64).sqrt()
}

/// Precision and recall of the outlier decisions: `rejected` the edges GNC dropped,
/// `truth` the injected ones.
pub fn outlier_precision_recall(rejected: &[bool], truth: &[bool]) -> (f64, f64) {
    let tp = rejected
        .iter()
        .zip(truth)
        .filter(|(r, t)| **r && **t)
        .count() as f64;
    let rejected_count = rejected.iter().filter(|r| **r).count() as f64;
    let truth_count = truth.iter().filter(|t| **t).count() as f64;
    let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { 1.0 };
    (ratio(tp, rejected_count), ratio(tp, truth_count))
}
