//! Robust back ends for graphs with wrong loop closures: M-estimator kernels chosen by name,
//! graduated non-convexity around any optimizer, a seeded outlier injector and the error
//! measure of the outlier benchmark.
//!
//! * **Kernels** ([`Kernel`]): `huber[:c]`, `cauchy[:c]`, `gm[:c]` (Geman–McClure) set
//!   [`RobustKernel`] on the chosen edges, and the optimizer runs IRLS on them
//!   (`sparse_pose_adjustment` scales each edge's information by ρ'(s)). Scales are on the
//!   whitened residual norm; the defaults are the 95 %-efficiency constants of Huber (1.345)
//!   and Cauchy (2.3849) for a unit Gaussian, and GTSAM's default 1 for Geman–McClure. Started
//!   from odometry with many wrong closures these converge to whatever basin the start lies in.
//! * **Per edge class** ([`Kernels`], [`optimize_per_class`]): one kernel for the odometry
//!   and one for the loop closures ([`EdgeClass`]).
//! * **GNC-GM** (`gnc-gm[:c̄]`, [`Surrogate::GemanMcClure`]): the same paper's Geman–McClure
//!   surrogate, μ from 2 max s/c̄² down to 1 by 1/1.4; inliers are s ≤ c̄² at the end.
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
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Kernel {
    #[default]
    None,
    Huber(f64),
    Cauchy(f64),
    /// Geman–McClure M-estimator (IRLS), scale c on the whitened norm.
    GemanMcClure(f64),
    /// GNC with the truncated least-squares cost, threshold c̄ on the whitened norm.
    Gnc(f64),
    /// GNC with the Geman–McClure surrogate (Yang et al. 2020, GNC-GM), threshold c̄.
    GncGm(f64),
}

/// √χ²₃(0.99): the whitened-norm threshold GNC-TLS uses by default.
pub const GNC_DEFAULT_THRESHOLD: f64 = 3.368;

/// Geman–McClure's default scale: GTSAM's `mEstimator::GemanMcClure` default c = 1.
pub const GEMAN_MCCLURE_DEFAULT_SCALE: f64 = 1.0;

/// What [`Kernel::parse`] accepts, for error messages.
pub const KERNEL_SYNTAX: &str = "none, huber[:c], cauchy[:c], gm[:c] (Geman–McClure), gnc[:c] (GNC with truncated least squares), gnc-gm[:c] (GNC with Geman–McClure); c on the whitened residual norm";

impl Kernel {
    /// `none`, `huber[:c]`, `cauchy[:c]`, `gm[:c]` (or `geman-mcclure`), `gnc[:c]` (or
    /// `gnc-tls`), `gnc-gm[:c]`.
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
            "gm" | "geman-mcclure" => Ok(Kernel::GemanMcClure(value(GEMAN_MCCLURE_DEFAULT_SCALE)?)),
            "gnc" | "gnc-tls" => Ok(Kernel::Gnc(value(GNC_DEFAULT_THRESHOLD)?)),
            "gnc-gm" => Ok(Kernel::GncGm(value(GNC_DEFAULT_THRESHOLD)?)),
            _ => Err(SlamError::new(format!(
                "unknown kernel `{s}` ({KERNEL_SYNTAX})"
            ))),
        }
    }

    /// The per-edge kernel of an M-estimator (`None` for `none` and GNC).
    pub fn edge_kernel(&self) -> Option<RobustKernel> {
        match *self {
            Kernel::Huber(c) => Some(RobustKernel::Huber(c)),
            Kernel::Cauchy(c) => Some(RobustKernel::Cauchy(c)),
            Kernel::GemanMcClure(c) => Some(RobustKernel::GemanMcClure(c)),
            Kernel::None | Kernel::Gnc(_) | Kernel::GncGm(_) => None,
        }
    }

    /// GNC's surrogate and threshold, for the GNC kernels.
    pub fn gnc(&self) -> Option<(Surrogate, f64)> {
        match *self {
            Kernel::Gnc(c) => Some((Surrogate::Tls, c)),
            Kernel::GncGm(c) => Some((Surrogate::GemanMcClure, c)),
            _ => None,
        }
    }
}

impl std::fmt::Display for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Kernel::None => write!(f, "none"),
            Kernel::Huber(c) => write!(f, "huber:{c}"),
            Kernel::Cauchy(c) => write!(f, "cauchy:{c}"),
            Kernel::GemanMcClure(c) => write!(f, "gm:{c}"),
            Kernel::Gnc(c) => write!(f, "gnc:{c}"),
            Kernel::GncGm(c) => write!(f, "gnc-gm:{c}"),
        }
    }
}

/// The edge classes a kernel is chosen for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EdgeClass {
    /// In a file, an edge between consecutive nodes; in a pipeline's graph, an edge without a
    /// kernel (the map store's sequential edges).
    Odometry,
    /// Every other edge.
    LoopClosure,
}

impl EdgeClass {
    pub const ALL: [EdgeClass; 2] = [EdgeClass::Odometry, EdgeClass::LoopClosure];

    pub fn name(self) -> &'static str {
        match self {
            EdgeClass::Odometry => "odometry",
            EdgeClass::LoopClosure => "loop-closure",
        }
    }

    pub fn parse(s: &str) -> Result<EdgeClass> {
        match s.trim() {
            "odometry" => Ok(EdgeClass::Odometry),
            "loop-closure" | "loop-closures" | "loop_closure" => Ok(EdgeClass::LoopClosure),
            other => Err(SlamError::new(format!(
                "unknown edge class `{other}` (odometry, loop-closure)"
            ))),
        }
    }

    /// The class of each edge given the loop-closure flags.
    pub fn of(is_loop_closure: bool) -> EdgeClass {
        if is_loop_closure {
            EdgeClass::LoopClosure
        } else {
            EdgeClass::Odometry
        }
    }
}

/// A kernel per edge class. `Kernel::None` keeps the edges' own kernels.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Kernels {
    pub odometry: Kernel,
    pub loop_closure: Kernel,
}

impl Kernels {
    /// `kernel` on the loop closures, odometry untouched.
    pub fn loop_closures(kernel: Kernel) -> Kernels {
        Kernels {
            odometry: Kernel::None,
            loop_closure: kernel,
        }
    }

    /// `kernel` on every edge.
    pub fn all(kernel: Kernel) -> Kernels {
        Kernels {
            odometry: kernel,
            loop_closure: kernel,
        }
    }

    pub fn get(&self, class: EdgeClass) -> Kernel {
        match class {
            EdgeClass::Odometry => self.odometry,
            EdgeClass::LoopClosure => self.loop_closure,
        }
    }

    pub fn is_none(&self) -> bool {
        self.odometry == Kernel::None && self.loop_closure == Kernel::None
    }

    /// Any M-estimator (then the objective is robust, not least squares).
    pub fn has_m_estimator(&self) -> bool {
        EdgeClass::ALL
            .iter()
            .any(|&c| self.get(c).edge_kernel().is_some())
    }

    /// The GNC surrogate and threshold of the classes that use GNC; refused when two classes
    /// ask for different ones (one GNC run weights all its candidates with one rule).
    pub fn gnc(&self) -> Result<Option<(Surrogate, f64)>> {
        match (self.odometry.gnc(), self.loop_closure.gnc()) {
            (Some(a), Some(b)) if a != b => Err(SlamError::new(format!(
                "odometry kernel `{}` and loop-closure kernel `{}`: GNC runs once over all its candidate edges, so both classes must use the same GNC kernel and threshold",
                self.odometry, self.loop_closure
            ))),
            (a, b) => Ok(a.or(b)),
        }
    }

    /// Kernels from `CLASS=K` or `K` items (`slam optimize --kernel`): a bare K goes to the
    /// loop closures, or to every edge with `all_edges` (`--kernel-edges all`). A class named
    /// twice, or a bare kernel next to class items, is refused.
    pub fn parse_items(items: &[String], all_edges: bool) -> Result<Kernels> {
        let mut out = Kernels::default();
        let mut seen: Vec<EdgeClass> = Vec::new();
        let mut bare = false;
        for item in items {
            let (classes, spec) = match item.split_once('=') {
                Some((c, k)) => (vec![EdgeClass::parse(c)?], k),
                None if all_edges => (EdgeClass::ALL.to_vec(), item.as_str()),
                None => (vec![EdgeClass::LoopClosure], item.as_str()),
            };
            let kernel = Kernel::parse(spec)?;
            if item.contains('=') {
                if all_edges {
                    return Err(SlamError::new(format!(
                        "`{item}`: --kernel-edges applies to a bare kernel only; name each class instead (odometry=K, loop-closure=K)"
                    )));
                }
            } else {
                bare = true;
            }
            for c in classes {
                if seen.contains(&c) {
                    return Err(SlamError::new(format!(
                        "`{item}`: a kernel for the {} edges was already given{}",
                        c.name(),
                        if bare {
                            " (a bare kernel is the loop closures')"
                        } else {
                            ""
                        }
                    )));
                }
                seen.push(c);
                match c {
                    EdgeClass::Odometry => out.odometry = kernel,
                    EdgeClass::LoopClosure => out.loop_closure = kernel,
                }
            }
        }
        out.gnc()?;
        Ok(out)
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

/// GNC's surrogate of the robust cost.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surrogate {
    /// Truncated least squares `min(s, c̄²)`; μ grows from near 0 (convex) to ∞.
    Tls,
    /// Geman–McClure `c̄² s/(c̄² + s)`; μ falls from large (convex) to 1.
    GemanMcClure,
}

/// Settings of [`gnc`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GncSettings {
    pub surrogate: Surrogate,
    /// c̄, on the whitened residual norm.
    pub threshold: f64,
    /// μ's growth (TLS) or shrink (GM) factor per outer iteration (the paper's 1.4).
    pub mu_factor: f64,
    pub max_iterations: u32,
    /// First solve: Cauchy IRLS with this scale on the candidates instead of least squares
    /// (`None`: least squares, the paper's start). Default 1.
    pub cauchy_start: Option<f64>,
}

impl Default for GncSettings {
    fn default() -> Self {
        GncSettings {
            surrogate: Surrogate::Tls,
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

/// GNC (see the module docs) with `optimizer` as the weighted least-squares solver, on
/// `graph` from its poses; `candidates[k]` says whether edge k may be rejected. The report's
/// poses are the final binary-weight solve's, its costs those of the graph without weights
/// (outliers included), its iterations the sum over all solves.
pub fn gnc(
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
    let count = candidates.iter().filter(|c| **c).count().max(1) as f64;
    let mut mu;
    let mut gm_residuals = None;
    match settings.surrogate {
        Surrogate::Tls => {
            mu = if s_max > c2 {
                c2 / (2.0 * s_max - c2)
            } else {
                f64::INFINITY
            };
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
                    // Binary weights are final only when they are the truncated cost's own
                    // decision at the new poses (kept ⇔ s ≤ c̄²); before that, rejected edges
                    // whose residual the other edges have since reduced get the chance to
                    // return as μ grows.
                    let consistent =
                        (0..m).all(|k| !candidates[k] || (weights[k] > 0.5) == (s[k] <= c2));
                    if (fuzzy < 1e-6 * count && consistent) || iterations >= settings.max_iterations
                    {
                        break;
                    }
                    mu *= settings.mu_factor;
                }
            }
        }
        Surrogate::GemanMcClure => {
            // Yang et al. 2020, GNC-GM: ρ_μ(s) = μc̄²s/(μc̄² + s), w = (μc̄²/(s + μc̄²))²,
            // μ₀ = 2 max s/c̄² (convex over the residuals seen), μ ← μ/1.4 down to 1 (GM).
            mu = (2.0 * s_max / c2).max(1.0);
            let mut s = s;
            loop {
                for k in 0..m {
                    if candidates[k] {
                        let b = mu * c2;
                        weights[k] = (b / (s[k] + b)).powi(2);
                    }
                }
                iterations += 1;
                let r = optimizer.optimize(&weighted(graph, &weights, &poses).view())?;
                inner += r.iterations;
                poses = r.poses;
                s = residuals(&poses, &graph.edges)?;
                if mu <= 1.0 || iterations >= settings.max_iterations {
                    break;
                }
                mu = (mu / settings.mu_factor).max(1.0);
            }
            gm_residuals = Some(s);
        }
    }
    let inliers: Vec<bool> = match &gm_residuals {
        None => weights
            .iter()
            .zip(candidates)
            .map(|(w, c)| !c || *w > 0.5)
            .collect(),
        // GM's weights are never binary: the inliers are the edges within the threshold at
        // the GM solution (the truncated cost's rule), for the final solve and the
        // certificate of the inlier subgraph.
        Some(s) => s
            .iter()
            .zip(candidates)
            .map(|(s, c)| !c || *s <= c2)
            .collect(),
    };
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

/// Optimises `graph` with a kernel per edge class (`is_loop_closure[k]` gives edge k's class):
/// the M-estimators are set on their classes' edges (the optimizer runs IRLS), a class with
/// `Kernel::None` keeps its edges' own kernels, and when a class uses GNC, [`gnc`] wraps
/// `optimizer` with that class's edges as candidates (their own kernels removed; the other
/// class's kernel stays on its edges inside every GNC solve).
pub fn optimize_per_class(
    optimizer: &mut dyn Optimizer,
    graph: &PoseGraph,
    is_loop_closure: &[bool],
    kernels: &Kernels,
) -> Result<(OptimizeReport, Option<GncReport>)> {
    if is_loop_closure.len() != graph.edges.len() {
        return Err(SlamError::new(format!(
            "{} loop-closure flags for {} edges",
            is_loop_closure.len(),
            graph.edges.len()
        )));
    }
    let gnc_kernel = kernels.gnc()?;
    let mut g = graph.clone();
    let mut candidates = vec![false; g.edges.len()];
    for ((e, &lc), cand) in g.edges.iter_mut().zip(is_loop_closure).zip(&mut candidates) {
        let k = kernels.get(EdgeClass::of(lc));
        if let Some(rk) = k.edge_kernel() {
            e.robust = rk;
        } else if k.gnc().is_some() {
            e.robust = RobustKernel::None;
            *cand = true;
        }
    }
    match gnc_kernel {
        None => Ok((optimizer.optimize(&g.view())?, None)),
        Some((surrogate, threshold)) => {
            let settings = GncSettings {
                surrogate,
                threshold,
                ..GncSettings::default()
            };
            let (r, report) = gnc(optimizer, &g, &candidates, &settings)?;
            Ok((r, Some(report)))
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn items(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn kernels_parse_per_class_and_in_the_old_spelling() {
        assert_eq!(Kernel::parse("gm").unwrap(), Kernel::GemanMcClure(1.0));
        assert_eq!(
            Kernel::parse("geman-mcclure:2").unwrap(),
            Kernel::GemanMcClure(2.0)
        );
        assert_eq!(Kernel::parse("gnc-gm:2.5").unwrap(), Kernel::GncGm(2.5));
        assert_eq!(
            Kernel::parse("gnc-tls").unwrap(),
            Kernel::Gnc(GNC_DEFAULT_THRESHOLD)
        );
        for k in ["gm:0.5", "gnc-gm:3", "huber:1.5", "none"] {
            assert_eq!(
                Kernel::parse(&Kernel::parse(k).unwrap().to_string()).unwrap(),
                Kernel::parse(k).unwrap()
            );
        }
        // The old spelling: a bare kernel is the loop closures', or every edge's with `all`.
        assert_eq!(
            Kernels::parse_items(&items(&["cauchy:1"]), false).unwrap(),
            Kernels::loop_closures(Kernel::Cauchy(1.0))
        );
        assert_eq!(
            Kernels::parse_items(&items(&["gm:2"]), true).unwrap(),
            Kernels::all(Kernel::GemanMcClure(2.0))
        );
        assert_eq!(
            Kernels::parse_items(&[], false).unwrap(),
            Kernels::default()
        );
        assert_eq!(
            Kernels::parse_items(
                &items(&["loop-closure=cauchy:1", "odometry=huber:3"]),
                false
            )
            .unwrap(),
            Kernels {
                odometry: Kernel::Huber(3.0),
                loop_closure: Kernel::Cauchy(1.0)
            }
        );
        // A bare kernel next to an odometry one.
        assert_eq!(
            Kernels::parse_items(&items(&["gm", "odometry=huber"]), false).unwrap(),
            Kernels {
                odometry: Kernel::Huber(1.345),
                loop_closure: Kernel::GemanMcClure(1.0)
            }
        );
    }

    #[test]
    fn bad_kernel_items_are_refused_with_the_reason() {
        let err = |v: &[&str], all: bool| {
            Kernels::parse_items(&items(v), all)
                .unwrap_err()
                .to_string()
        };
        assert!(err(&["walls=huber"], false).contains("unknown edge class `walls`"));
        assert!(err(&["odometry=huber", "odometry=cauchy"], false).contains("already given"));
        assert!(err(&["gm", "loop-closure=cauchy"], false).contains("already given"));
        assert!(err(&["odometry=gnc", "loop-closure=gnc-gm"], false).contains("same GNC kernel"));
        assert!(err(&["odometry=gnc:2", "gnc:3"], false).contains("same GNC kernel"));
        assert!(err(&["odometry=huber"], true).contains("--kernel-edges applies to a bare kernel"));
        assert!(err(&["odometry=tukey"], false).contains("unknown kernel `tukey`"));
        assert!(err(&["gm:0"], false).contains("not a positive number"));
        // The same GNC on both classes is one run over every edge.
        assert_eq!(
            Kernels::parse_items(&items(&["odometry=gnc", "loop-closure=gnc"]), false)
                .unwrap()
                .gnc()
                .unwrap(),
            Some((Surrogate::Tls, GNC_DEFAULT_THRESHOLD))
        );
    }
}
