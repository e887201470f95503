//! Sparse pose adjustment of a planar pose graph: the solver of the `sparse_pose_adjustment`
//! optimizer plugin (plugins/optimizer-sparse), with which the `sdp_relaxation` plugin also
//! refines its rounding.
//!
//! Reproduces Konolige et al., "Efficient Sparse Pose Adjustment for 2D Mapping" (IROS 2010) as
//! Cartographer uses it (`mapping/internal/optimization/optimization_problem_2d.cc`, solved with
//! Ceres): Levenberg–Marquardt on the pose-graph residual of every edge, with analytic SE(2)
//! Jacobians, the normal equations assembled block by block into a sparse matrix, and solved by
//! sparse Cholesky (faer, AMD ordering). The symbolic factorisation is computed once per sparsity
//! pattern and reused across LM iterations and across calls on graphs with the same structure
//! (Cartographer re-optimises the same growing graph many times).
//!
//! * Residual: `e = t2v(Z⁻¹·(Xᵢ⁻¹·Xⱼ))` ([`edge_error`], g2o's `EdgeSE2`), whitened by
//!   the edge information Ω. With [`RotationError::Chordal`] the heading residual is `2 sin(eθ/2)`
//!   instead of `eθ`: then `Ω_θθ (2 sin(eθ/2))² = ½Ω_θθ‖Rⱼ − RᵢR̃‖²_F`, the chordal rotation distance of
//!   SE-Sync's objective, while small residuals are unchanged.
//! * Cost: `½ Σ ρ(eᵀΩe)` (the Ceres / GTSAM convention; g2o's χ² is `Σ eᵀΩe`, twice the robust-free
//!   cost). ρ is the identity, Huber, Cauchy or Geman–McClure on the whitened norm
//!   ([`robust_loss`]); robust edges enter the normal equations with the IRLS weight ρ'(s)
//!   ([`robust_weight`]: `min(1, δ/√s)` for Huber, `1/(1 + s/c²)` for Cauchy, `c⁴/(c² + s)²`
//!   for Geman–McClure).
//! * LM step control as Ceres's `LEVENBERG_MARQUARDT` strategy (Cartographer's solver): damping
//!   `λ·diag(H)` with the diagonal clamped to [1e-6, 1e32], initial λ = 1e-4 (Ceres's initial trust
//!   region radius 1e4), gain-ratio update of λ (Nielsen), and Ceres's three stopping tests
//!   (function, gradient and parameter tolerances, with its defaults).
//! * Poses are updated additively in (x, y, θ), θ wrapped (g2o's `VertexSE2::oplusImpl`; Cartographer
//!   optimises (x, y, θ) the same way). Nodes flagged `fixed` are not variables.

use slam_core::stages::{GraphEdge, OptimizeReport, Optimizer, PoseGraphView, RobustKernel};
use slam_core::{Pose2, Result, SlamError, normalize_angle};

use crate::robust::{Kernel, Kernels, optimize_per_class};
use crate::spd::{BlockPattern, SpdSolver};
use slam_core::pose_graph::{edge_error, robust_loss, robust_weight, whitened_sq};
use slam_core::stages::PoseGraph;

/// Heading residual of an edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RotationError {
    Angle,
    Chordal,
}

/// Validated settings of one optimizer instance.
#[derive(Clone, Debug, PartialEq)]
pub struct SpaSettings {
    pub max_iterations: u32,
    pub function_tolerance: f64,
    pub gradient_tolerance: f64,
    pub parameter_tolerance: f64,
    pub initial_lambda: f64,
    pub rotation_error: RotationError,
    /// Robust treatment of the edges that carry a kernel (a front end's loop closures):
    /// `None` keeps each edge's own kernel; an M-estimator replaces it; GNC wraps the solve
    /// ([`crate::robust::gnc`]) with those edges as candidates and no kernel.
    pub loop_closure_kernel: Kernel,
    /// The same for the edges without a kernel (the map store's sequential edges).
    pub odometry_kernel: Kernel,
}

impl Default for SpaSettings {
    /// The plugin's defaults (`SpaParams` of plugins/optimizer-sparse): Cartographer's 50
    /// iterations and Ceres's tolerances and initial trust region, the angle residual.
    fn default() -> Self {
        SpaSettings {
            max_iterations: 50,
            function_tolerance: 1e-6,
            gradient_tolerance: 1e-10,
            parameter_tolerance: 1e-8,
            initial_lambda: 1e-4,
            rotation_error: RotationError::Angle,
            loop_closure_kernel: Kernel::None,
            odometry_kernel: Kernel::None,
        }
    }
}

/// Whitened residual of an edge: `e` with the heading term per `rot`.
fn residual(poses: &[Pose2], edge: &GraphEdge, rot: RotationError) -> Result<[f64; 3]> {
    let mut e = edge_error(poses, edge)?;
    if rot == RotationError::Chordal {
        e[2] = 2.0 * (0.5 * e[2]).sin();
    }
    Ok(e)
}

/// `½ Σ ρ(rᵀΩr)` over the edges: the cost this optimizer minimises.
pub fn spa_cost(poses: &[Pose2], edges: &[GraphEdge], rot: RotationError) -> Result<f64> {
    let mut sum = 0.0;
    for edge in edges {
        let r = residual(poses, edge, rot)?;
        sum += robust_loss(&edge.robust, whitened_sq(&r, &edge.information));
    }
    Ok(0.5 * sum)
}

/// Checks what the contract leaves to the optimiser: matching lengths, indices in range, finite
/// numbers, positive semidefinite information, positive Huber scales.
pub fn validate(graph: &PoseGraphView<'_>) -> Result<()> {
    let n = graph.poses.len();
    if graph.fixed.len() != n {
        return Err(SlamError::new(format!(
            "pose graph has {n} poses but {} fixed flags",
            graph.fixed.len()
        )));
    }
    if let Some(i) = graph
        .poses
        .iter()
        .position(|p| !(p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()))
    {
        return Err(SlamError::new(format!("pose graph node {i} is not finite")));
    }
    for (k, e) in graph.edges.iter().enumerate() {
        let name = || format!("pose graph edge {k} ({}→{})", e.from, e.to);
        if e.from as usize >= n || e.to as usize >= n {
            return Err(SlamError::new(format!(
                "{}: node index out of range ({n} poses)",
                name()
            )));
        }
        let m = e.measurement;
        if !(m.x.is_finite() && m.y.is_finite() && m.theta.is_finite()) {
            return Err(SlamError::new(format!(
                "{}: measurement is not finite",
                name()
            )));
        }
        let [xx, xy, xt, yy, yt, tt] = e.information;
        if e.information.iter().any(|v| !v.is_finite()) {
            return Err(SlamError::new(format!(
                "{}: information is not finite",
                name()
            )));
        }
        // Positive semidefinite ⇔ every principal minor ≥ 0 (tolerance for rounding).
        let tol = -1e-9 * (xx.abs() + yy.abs() + tt.abs()).powi(2).max(1e-300);
        let minors = [
            xx,
            yy,
            tt,
            xx * yy - xy * xy,
            xx * tt - xt * xt,
            yy * tt - yt * yt,
            xx * (yy * tt - yt * yt) - xy * (xy * tt - yt * xt) + xt * (xy * yt - yy * xt),
        ];
        if minors.iter().any(|&d| d < tol) {
            return Err(SlamError::new(format!(
                "{}: information matrix is not positive semidefinite",
                name()
            )));
        }
        let scale = match e.robust {
            RobustKernel::None => None,
            RobustKernel::Huber(d) => Some(("Huber", d)),
            RobustKernel::Cauchy(c) => Some(("Cauchy", c)),
            RobustKernel::GemanMcClure(c) => Some(("Geman–McClure", c)),
        };
        if let Some((kernel, d)) = scale
            && !(d.is_finite() && d > 0.0)
        {
            return Err(SlamError::new(format!(
                "{}: {kernel} scale {d} is not a positive number",
                name()
            )));
        }
    }
    Ok(())
}

/// Where each edge's blocks go in the upper-triangular Hessian.
#[derive(Clone, Copy, Debug)]
struct EdgeSlots {
    /// Variable block of `from` / `to`, if free.
    from: Option<usize>,
    to: Option<usize>,
}

/// The Hessian's block structure for one graph structure.
struct Structure {
    /// Free variable block of each node.
    block: Vec<Option<usize>>,
    edges: Vec<EdgeSlots>,
    blocks: BlockPattern,
}

impl Structure {
    fn new(fixed: &[bool], edges: &[GraphEdge]) -> Structure {
        let mut block = vec![None; fixed.len()];
        let mut nb = 0;
        for (b, &f) in block.iter_mut().zip(fixed) {
            if !f {
                *b = Some(nb);
                nb += 1;
            }
        }
        let slots: Vec<EdgeSlots> = edges
            .iter()
            .map(|e| EdgeSlots {
                from: block[e.from as usize],
                to: block[e.to as usize],
            })
            .collect();
        let pairs = slots.iter().filter_map(|s| s.from.zip(s.to));
        let blocks = BlockPattern::new(nb, 3, pairs);
        Structure {
            block,
            edges: slots,
            blocks,
        }
    }
}

/// A solver cached with the graph structure it was built for.
struct Cache {
    fixed: Vec<bool>,
    pairs: Vec<(u32, u32)>,
    structure: Structure,
    solver: SpdSolver,
}

/// Sparse pose adjustment: the `sparse_pose_adjustment` optimizer.
pub struct SparsePoseAdjustment {
    settings: SpaSettings,
    cache: Option<Cache>,
    symbolic_factorizations: u64,
}

impl SparsePoseAdjustment {
    pub fn new(settings: SpaSettings) -> Self {
        SparsePoseAdjustment {
            settings,
            cache: None,
            symbolic_factorizations: 0,
        }
    }

    pub fn settings(&self) -> &SpaSettings {
        &self.settings
    }

    /// How many symbolic factorisations this instance has computed (one per new structure).
    pub fn symbolic_factorizations(&self) -> u64 {
        self.symbolic_factorizations
    }

    fn cache_for(&mut self, fixed: &[bool], edges: &[GraphEdge]) -> Result<&mut Cache> {
        let same = self.cache.as_ref().is_some_and(|c| {
            c.fixed == fixed
                && c.pairs.len() == edges.len()
                && c.pairs
                    .iter()
                    .zip(edges)
                    .all(|(&(a, b), e)| a == e.from && b == e.to)
        });
        if !same {
            let structure = Structure::new(fixed, edges);
            let solver = SpdSolver::new(structure.blocks.pattern().clone())?;
            self.symbolic_factorizations += 1;
            self.cache = Some(Cache {
                fixed: fixed.to_vec(),
                pairs: edges.iter().map(|e| (e.from, e.to)).collect(),
                structure,
                solver,
            });
        }
        Ok(self.cache.as_mut().expect("cache set above"))
    }
}

/// Gauss–Newton system at `poses`: upper Hessian values, gradient, and robust cost.
fn linearize(
    s: &Structure,
    poses: &[Pose2],
    edges: &[GraphEdge],
    rot: RotationError,
    h: &mut [f64],
    g: &mut [f64],
) -> Result<()> {
    h.iter_mut().for_each(|v| *v = 0.0);
    g.iter_mut().for_each(|v| *v = 0.0);
    for (edge, slots) in edges.iter().zip(&s.edges) {
        if slots.from.is_none() && slots.to.is_none() || edge.from == edge.to {
            continue;
        }
        let pi = poses[edge.from as usize];
        let pj = poses[edge.to as usize];
        let e = edge_error(poses, edge)?;
        let (mut r, mut dr) = (e, 1.0);
        if rot == RotationError::Chordal {
            r[2] = 2.0 * (0.5 * e[2]).sin();
            dr = (0.5 * e[2]).cos();
        }
        let [xx, xy, xt, yy, yt, tt] = edge.information;
        let w = robust_weight(&edge.robust, whitened_sq(&r, &edge.information));
        let om = [[xx, xy, xt], [xy, yy, yt], [xt, yt, tt]].map(|row| row.map(|v| v * w));
        // q = Rᵢᵀ(tⱼ − tᵢ); e_xy = R_zᵀ(q − t_z); e_θ = θⱼ − θᵢ − θ_z.
        let (si, ci) = pi.theta.sin_cos();
        let (dx, dy) = (pj.x - pi.x, pj.y - pi.y);
        let q = [ci * dx + si * dy, -si * dx + ci * dy];
        let (sz, cz) = edge.measurement.theta.sin_cos();
        let rzt = |v: [f64; 2]| [cz * v[0] + sz * v[1], -sz * v[0] + cz * v[1]];
        // M = R_zᵀRᵢᵀ: columns are R_zᵀ applied to Rᵢᵀ's columns.
        let m0 = rzt([ci, -si]);
        let m1 = rzt([si, ci]);
        let dth = rzt([q[1], -q[0]]);
        let jj = [[m0[0], m1[0], 0.0], [m0[1], m1[1], 0.0], [0.0, 0.0, dr]];
        let ji = [
            [-m0[0], -m1[0], dth[0]],
            [-m0[1], -m1[1], dth[1]],
            [0.0, 0.0, -dr],
        ];
        // ΩJ and Ωr.
        let mul = |a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]| {
            let mut o = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    o[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
                }
            }
            o
        };
        let tr = |a: &[[f64; 3]; 3]| {
            let mut o = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    o[i][j] = a[j][i];
                }
            }
            o
        };
        let omr = [0, 1, 2].map(|i| om[i][0] * r[0] + om[i][1] * r[1] + om[i][2] * r[2]);
        let flat = |m: [[f64; 3]; 3]| m.concat();
        let mut push = |jac: &[[f64; 3]; 3], b: usize| {
            for c in 0..3 {
                g[3 * b + c] += jac[0][c] * omr[0] + jac[1][c] * omr[1] + jac[2][c] * omr[2];
            }
            let blk = mul(&tr(jac), &mul(&om, jac));
            s.blocks.add_pair(h, b, b, &flat(blk));
        };
        if let Some(a) = slots.from {
            push(&ji, a);
        }
        if let Some(b) = slots.to {
            push(&jj, b);
        }
        if let (Some(a), Some(b)) = (slots.from, slots.to)
            && a != b
        {
            s.blocks
                .add_pair(h, a, b, &flat(mul(&tr(&ji), &mul(&om, &jj))));
        }
    }
    Ok(())
}

/// The solver without its loop-closure kernel, for GNC to wrap.
struct Plain<'a>(&'a mut SparsePoseAdjustment);

impl Optimizer for Plain<'_> {
    fn optimize(&mut self, graph: &PoseGraphView<'_>) -> Result<OptimizeReport> {
        self.0.optimize_plain(graph)
    }
}

impl Optimizer for SparsePoseAdjustment {
    fn optimize(&mut self, graph: &PoseGraphView<'_>) -> Result<OptimizeReport> {
        let kernels = Kernels {
            odometry: self.settings.odometry_kernel,
            loop_closure: self.settings.loop_closure_kernel,
        };
        if kernels.is_none() {
            return self.optimize_plain(graph);
        }
        validate(graph)?;
        let g = PoseGraph {
            poses: graph.poses.to_vec(),
            fixed: graph.fixed.to_vec(),
            edges: graph.edges.to_vec(),
        };
        // In a pipeline's graph the front end marks its loop closures by giving them a kernel.
        let is_loop_closure: Vec<bool> = g
            .edges
            .iter()
            .map(|e| e.robust != RobustKernel::None)
            .collect();
        let mut r = optimize_per_class(&mut Plain(self), &g, &is_loop_closure, &kernels)?.0;
        // The report's costs are the contract's, on the graph as given.
        r.initial_cost = spa_cost(
            graph.poses.as_slice(),
            graph.edges.as_slice(),
            self.settings.rotation_error,
        )?;
        r.final_cost = spa_cost(
            &r.poses,
            graph.edges.as_slice(),
            self.settings.rotation_error,
        )?;
        Ok(r)
    }
}

impl SparsePoseAdjustment {
    fn optimize_plain(&mut self, graph: &PoseGraphView<'_>) -> Result<OptimizeReport> {
        validate(graph)?;
        let settings = self.settings.clone();
        let rot = settings.rotation_error;
        let edges = graph.edges.as_slice();
        let mut poses = graph.poses.to_vec();
        let initial_cost = spa_cost(&poses, edges, rot)?;
        let cache = self.cache_for(graph.fixed.as_slice(), edges)?;
        let (s, solver) = (&cache.structure, &mut cache.solver);
        let n = s.blocks.pattern().n;
        if n == 0 || edges.is_empty() {
            return Ok(OptimizeReport {
                poses,
                iterations: 0,
                initial_cost,
                final_cost: initial_cost,
                converged: true,
            });
        }
        let mut h = vec![0.0; s.blocks.pattern().nnz()];
        let mut g = vec![0.0; n];
        let mut a = vec![0.0; h.len()];
        let mut step = vec![0.0; n];
        let diag_pos = s.blocks.diagonal();
        let mut cost = initial_cost;
        linearize(s, &poses, edges, rot, &mut h, &mut g)?;
        let mut lambda = settings.initial_lambda;
        let mut nu = 2.0;
        let mut iterations = 0;
        let mut converged = g.iter().all(|v| v.abs() <= settings.gradient_tolerance);
        let mut trial = poses.clone();
        while !converged && iterations < settings.max_iterations {
            iterations += 1;
            a.copy_from_slice(&h);
            for &p in &diag_pos {
                a[p] += lambda * h[p].clamp(1e-6, 1e32);
            }
            if !solver.factorize(&a) {
                lambda *= nu;
                nu *= 2.0;
                continue;
            }
            step.iter_mut().zip(&g).for_each(|(d, gi)| *d = -gi);
            solver.solve(&mut step);
            // Predicted decrease of the quadratic model: −gᵀΔ − ½ΔᵀHΔ = ½Δᵀ(λDΔ − g).
            let mut predicted = 0.0;
            for (k, &p) in diag_pos.iter().enumerate() {
                predicted += 0.5 * step[k] * (lambda * h[p].clamp(1e-6, 1e32) * step[k] - g[k]);
            }
            let mut step_sq = 0.0;
            let mut x_sq = 0.0;
            for (i, p) in poses.iter().enumerate() {
                let t = &mut trial[i];
                *t = *p;
                if let Some(b) = s.block[i] {
                    let d = &step[3 * b..3 * b + 3];
                    t.x += d[0];
                    t.y += d[1];
                    t.theta = normalize_angle(t.theta + d[2]);
                    step_sq += d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                    x_sq += p.x * p.x + p.y * p.y + p.theta * p.theta;
                }
            }
            let new_cost = spa_cost(&trial, edges, rot)?;
            let gain = (cost - new_cost) / predicted;
            if new_cost.is_finite() && predicted > 0.0 && gain > 0.0 {
                let decrease = cost - new_cost;
                std::mem::swap(&mut poses, &mut trial);
                cost = new_cost;
                lambda *= (1.0 - (2.0 * gain - 1.0).powi(3)).max(1.0 / 3.0);
                nu = 2.0;
                linearize(s, &poses, edges, rot, &mut h, &mut g)?;
                let tol = settings.parameter_tolerance;
                converged = decrease <= settings.function_tolerance * cost.max(f64::MIN_POSITIVE)
                    || g.iter().all(|v| v.abs() <= settings.gradient_tolerance)
                    || step_sq.sqrt() <= tol * (x_sq.sqrt() + tol);
            } else {
                lambda *= nu;
                nu *= 2.0;
                if lambda.is_nan() || lambda >= 1e32 {
                    // Ceres stops when the trust region collapses: no step can decrease the cost.
                    converged = true;
                }
            }
        }
        Ok(OptimizeReport {
            poses,
            iterations,
            initial_cost,
            final_cost: cost,
            converged,
        })
    }
}
