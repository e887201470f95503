//! One pose-graph solve as the `slam optimize` command and the benchmarks run it: initialise,
//! optimise with any [`Optimizer`], certify, with the wall time of each step.

use std::time::Instant;

use crate::certificate::{Certificate, CertificateOptions, certify};
use crate::init;
use crate::robust::{EdgeClass, GncReport, Kernels, optimize_per_class};
use crate::sesync::{chi2, isotropic_graph, objective};
use slam_core::pose_graph::{edge_error, robust_weight, whitened_sq};
use slam_core::stages::{GraphEdge, Optimizer, PoseGraph};
use slam_core::{Pose2, Result, SlamError};

/// The initial guess.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Init {
    Chordal,
    Odometry,
    /// The poses in the file.
    File,
}

impl Init {
    pub fn parse(s: &str) -> Result<Init> {
        match s {
            "chordal" => Ok(Init::Chordal),
            "odometry" => Ok(Init::Odometry),
            "file" => Ok(Init::File),
            _ => Err(SlamError::new(format!(
                "unknown initialisation `{s}` (chordal, odometry, file; `file` starts from the vertex poses of the graph being optimised)"
            ))),
        }
    }
}

/// What is minimised.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Objective {
    /// SE-Sync's F: the optimizer sees the isotropic graph diag(τ, τ, 2κ).
    SeSync,
    /// g2o's χ²: the optimizer sees the file's information.
    G2o,
}

impl Objective {
    pub fn parse(s: &str) -> Result<Objective> {
        match s {
            "se-sync" => Ok(Objective::SeSync),
            "g2o" => Ok(Objective::G2o),
            _ => Err(SlamError::new(format!(
                "unknown objective `{s}` (se-sync, g2o)"
            ))),
        }
    }
}

/// The result of [`solve`].
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub poses: Vec<Pose2>,
    pub f_initial: f64,
    pub f: f64,
    pub chi2_initial: f64,
    pub chi2: f64,
    pub iterations: u32,
    pub converged: bool,
    /// With GNC: the certificate of the inlier subgraph (the edges GNC kept). With Huber or
    /// Cauchy: none, since the certificate is for the least-squares objective only.
    pub certificate: Option<Certificate>,
    /// GNC's decisions, when it ran.
    pub gnc: Option<GncReport>,
    /// Per edge class (odometry, loop closure): what its kernel did.
    pub classes: Vec<ClassReport>,
    pub init_seconds: f64,
    pub solve_seconds: f64,
    pub certify_seconds: f64,
}

/// One edge class's figures at the result, on the objective's graph (isotropic for F).
#[derive(Clone, Debug, PartialEq)]
pub struct ClassReport {
    pub class: EdgeClass,
    pub kernel: crate::robust::Kernel,
    pub edges: usize,
    /// Largest squared whitened residual.
    pub max_residual_sq: f64,
    /// Edges whose IRLS weight under the class's M-estimator is below ½ (0 without one).
    pub down_weighted: usize,
    /// Edges GNC rejected (with GNC on this class).
    pub rejected: Option<usize>,
}

impl Outcome {
    pub fn total_seconds(&self) -> f64 {
        self.init_seconds + self.solve_seconds + self.certify_seconds
    }
}

/// The initial poses of `graph` by `how`.
pub fn initial_poses(graph: &PoseGraph, has_vertices: bool, how: Init) -> Result<Vec<Pose2>> {
    let n = graph.poses.len();
    let anchor = graph.poses.first().copied().unwrap_or(Pose2::IDENTITY);
    match how {
        Init::Chordal => init::chordal(n, &graph.edges, 0, anchor),
        Init::Odometry => init::odometry(n, &graph.edges, 0, anchor),
        Init::File if has_vertices => Ok(graph.poses.clone()),
        Init::File => Err(SlamError::new(
            "--init file: the file has no VERTEX lines (its nodes appear in edges only), so it gives no poses to start from: use --init chordal or odometry",
        )),
    }
}

/// Initialises, optimises `graph` for `objective` and (if asked) certifies the result.
pub fn solve(
    graph: &PoseGraph,
    has_vertices: bool,
    init: Init,
    objective_kind: Objective,
    optimizer: &mut dyn Optimizer,
    certificate: Option<&CertificateOptions>,
) -> Result<Outcome> {
    solve_robust(
        graph,
        has_vertices,
        init,
        objective_kind,
        optimizer,
        certificate,
        &Kernels::default(),
        &[],
    )
}

/// [`solve`] with a kernel per edge class, `is_loop_closure` flagging the loop closures.
///
/// With a kernel on the loop closures the initialiser (chordal or odometry) sees only the
/// odometry edges when they connect the graph (odometry is trusted, the closures may be
/// wrong; also when the odometry has a kernel of its own), otherwise all of them. M-estimators set the edges'
/// [`RobustKernel`](slam_core::stages::RobustKernel) and the optimizer runs IRLS; no
/// certificate is computed then (it is for the least-squares objective). GNC wraps the
/// optimizer ([`crate::robust::gnc`]) and, without an M-estimator on the other class, the
/// certificate is computed on the inlier subgraph.
#[allow(clippy::too_many_arguments)]
pub fn solve_robust(
    graph: &PoseGraph,
    has_vertices: bool,
    init: Init,
    objective_kind: Objective,
    optimizer: &mut dyn Optimizer,
    certificate: Option<&CertificateOptions>,
    kernels: &Kernels,
    is_loop_closure: &[bool],
) -> Result<Outcome> {
    let t0 = Instant::now();
    let mut problem = match objective_kind {
        Objective::SeSync => isotropic_graph(graph),
        Objective::G2o => graph.clone(),
    };
    let robust = !kernels.is_none();
    if robust && is_loop_closure.len() != graph.edges.len() {
        return Err(SlamError::new(format!(
            "{} loop-closure flags for {} edges",
            is_loop_closure.len(),
            graph.edges.len()
        )));
    }
    // The odometry is trusted more than the closures even under its own kernel: a wrong
    // closure in the start would put it in the wrong basin.
    let trusted: Vec<GraphEdge> = if kernels.loop_closure != crate::robust::Kernel::None {
        graph
            .edges
            .iter()
            .zip(is_loop_closure)
            .filter(|(_, lc)| !**lc)
            .map(|(e, _)| *e)
            .collect()
    } else {
        Vec::new()
    };
    problem.poses = if !robust || init == Init::File || trusted.is_empty() {
        initial_poses(graph, has_vertices, init)?
    } else {
        let trusted = PoseGraph {
            edges: trusted,
            ..graph.clone()
        };
        initial_poses(&trusted, has_vertices, init)
            .or_else(|_| initial_poses(graph, has_vertices, init))?
    };
    let t1 = Instant::now();
    let (report, gnc) = if robust {
        optimize_per_class(optimizer, &problem, is_loop_closure, kernels)?
    } else {
        (optimizer.optimize(&problem.view())?, None)
    };
    if report.poses.len() != graph.poses.len() {
        return Err(SlamError::new(format!(
            "the optimizer returned {} poses for {} nodes",
            report.poses.len(),
            graph.poses.len()
        )));
    }
    if let Some(i) = report.poses.iter().position(|p| !p.is_finite()) {
        return Err(SlamError::new(format!(
            "the optimizer returned a non-finite pose for node {i}: {:?}",
            report.poses[i]
        )));
    }
    let t2 = Instant::now();
    let certificate = match &gnc {
        _ if kernels.has_m_estimator() => None,
        Some(g) => {
            let kept: Vec<GraphEdge> = graph
                .edges
                .iter()
                .zip(&g.inliers)
                .filter(|(_, k)| **k)
                .map(|(e, _)| *e)
                .collect();
            certificate
                .map(|o| certify(&report.poses, &kept, o))
                .transpose()?
        }
        None => certificate
            .map(|o| certify(&report.poses, &graph.edges, o))
            .transpose()?,
    };
    let classes = if robust {
        class_reports(
            &problem,
            &report.poses,
            is_loop_closure,
            kernels,
            gnc.as_ref(),
        )?
    } else {
        Vec::new()
    };
    let t3 = Instant::now();
    Ok(Outcome {
        f_initial: objective(&problem.poses, &graph.edges)?,
        f: objective(&report.poses, &graph.edges)?,
        chi2_initial: chi2(&problem.poses, &graph.edges)?,
        chi2: chi2(&report.poses, &graph.edges)?,
        poses: report.poses,
        iterations: report.iterations,
        converged: report.converged,
        certificate,
        gnc,
        classes,
        init_seconds: (t1 - t0).as_secs_f64(),
        solve_seconds: (t2 - t1).as_secs_f64(),
        certify_seconds: (t3 - t2).as_secs_f64(),
    })
}

/// Per-class figures of a robust solve at `poses` (see [`ClassReport`]).
fn class_reports(
    problem: &PoseGraph,
    poses: &[Pose2],
    is_loop_closure: &[bool],
    kernels: &Kernels,
    gnc: Option<&GncReport>,
) -> Result<Vec<ClassReport>> {
    let mut out = Vec::new();
    for class in EdgeClass::ALL {
        let kernel = kernels.get(class);
        let mut r = ClassReport {
            class,
            kernel,
            edges: 0,
            max_residual_sq: 0.0,
            down_weighted: 0,
            rejected: gnc.filter(|_| kernel.gnc().is_some()).map(|_| 0),
        };
        for (k, (e, &lc)) in problem.edges.iter().zip(is_loop_closure).enumerate() {
            if EdgeClass::of(lc) != class {
                continue;
            }
            r.edges += 1;
            let s = whitened_sq(&edge_error(poses, e)?, &e.information);
            r.max_residual_sq = r.max_residual_sq.max(s);
            if let Some(rk) = kernel.edge_kernel()
                && robust_weight(&rk, s) < 0.5
            {
                r.down_weighted += 1;
            }
            if let (Some(n), Some(g)) = (r.rejected.as_mut(), gnc)
                && !g.inliers[k]
            {
                *n += 1;
            }
        }
        out.push(r);
    }
    Ok(out)
}
