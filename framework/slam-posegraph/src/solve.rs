//! One pose-graph solve as the `slam optimize` command and the benchmarks run it: initialise,
//! optimise with any [`Optimizer`], certify, with the wall time of each step.

use std::time::Instant;

use crate::certificate::{Certificate, CertificateOptions, certify};
use crate::init;
use crate::robust::{GncReport, GncSettings, Kernel, gnc_tls};
use crate::sesync::{chi2, isotropic_graph, objective};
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
    pub init_seconds: f64,
    pub solve_seconds: f64,
    pub certify_seconds: f64,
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
        Kernel::None,
        &[],
    )
}

/// [`solve`] with `kernel` on the edges flagged in `candidates` (the loop closures).
///
/// With a kernel the initialiser (chordal or odometry) sees only the other edges when they
/// connect the graph (odometry is trusted, the closures may be wrong), otherwise all of them.
/// Huber and Cauchy set the candidates' [`RobustKernel`](slam_core::stages::RobustKernel)
/// and the optimizer runs IRLS; no certificate is computed (it is for the least-squares
/// objective). GNC wraps the optimizer ([`gnc_tls`]) and the certificate is computed on the
/// inlier subgraph.
#[allow(clippy::too_many_arguments)]
pub fn solve_robust(
    graph: &PoseGraph,
    has_vertices: bool,
    init: Init,
    objective_kind: Objective,
    optimizer: &mut dyn Optimizer,
    certificate: Option<&CertificateOptions>,
    kernel: Kernel,
    candidates: &[bool],
) -> Result<Outcome> {
    let t0 = Instant::now();
    let mut problem = match objective_kind {
        Objective::SeSync => isotropic_graph(graph),
        Objective::G2o => graph.clone(),
    };
    if kernel != Kernel::None && candidates.len() != graph.edges.len() {
        return Err(SlamError::new(format!(
            "{} loop-closure flags for {} edges",
            candidates.len(),
            graph.edges.len()
        )));
    }
    problem.poses = if kernel == Kernel::None || init == Init::File {
        initial_poses(graph, has_vertices, init)?
    } else {
        let trusted = PoseGraph {
            edges: graph
                .edges
                .iter()
                .zip(candidates)
                .filter(|(_, c)| !**c)
                .map(|(e, _)| *e)
                .collect(),
            ..graph.clone()
        };
        initial_poses(&trusted, has_vertices, init)
            .or_else(|_| initial_poses(graph, has_vertices, init))?
    };
    let t1 = Instant::now();
    let mut gnc = None;
    let report = match kernel {
        Kernel::None => optimizer.optimize(&problem.view())?,
        Kernel::Huber(_) | Kernel::Cauchy(_) => {
            let k = kernel.edge_kernel().expect("an M-estimator");
            for (e, &c) in problem.edges.iter_mut().zip(candidates) {
                if c {
                    e.robust = k;
                }
            }
            optimizer.optimize(&problem.view())?
        }
        Kernel::Gnc(threshold) => {
            let settings = GncSettings {
                threshold,
                ..GncSettings::default()
            };
            let (r, g) = gnc_tls(optimizer, &problem, candidates, &settings)?;
            gnc = Some(g);
            r
        }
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
    let certificate = match (&gnc, kernel) {
        (Some(g), _) => {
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
        (None, Kernel::Huber(_) | Kernel::Cauchy(_)) => None,
        _ => certificate
            .map(|o| certify(&report.poses, &graph.edges, o))
            .transpose()?,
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
        init_seconds: (t1 - t0).as_secs_f64(),
        solve_seconds: (t2 - t1).as_secs_f64(),
        certify_seconds: (t3 - t2).as_secs_f64(),
    })
}
