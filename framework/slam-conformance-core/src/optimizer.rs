//! Checks of an optimizer on a simulated two-lap loop: one pose per node, fixed nodes kept,
//! cost lowered, the loop recovered, a wrong loop closure under a Huber kernel contained,
//! identical answers, and bad graphs refused.

use slam_core::pose_graph::graph_cost;
use slam_core::stages::{GraphEdge, OptimizeReport, Optimizer, PoseGraph, RobustKernel};
use slam_core::{Pose2, Stage, StageKind, rng};

use crate::report::{Check, no_panic};
use crate::{Plugins, build};

/// Nodes per lap of the 4 m square.
const PER_LAP: usize = 40;
const ODOMETRY_INFO: [f64; 6] = [2500.0, 0.0, 0.0, 2500.0, 0.0, 10000.0];
const LOOP_INFO: [f64; 6] = [400.0, 0.0, 0.0, 400.0, 0.0, 1600.0];

/// A simulated graph: ground truth, the graph with dead-reckoned initial poses.
pub struct LoopGraph {
    pub truth: Vec<Pose2>,
    pub graph: PoseGraph,
}

/// Two laps round a 4 m square: odometry edges with noise (σ 2 cm, 0.01 rad per step, from a
/// fixed seed), loop closures with the true relative pose between the same corner of both
/// laps every 4th node; node 0 fixed at the truth. `wrong_closure` adds one closure that
/// claims two distant nodes coincide, under a Huber kernel.
pub fn loop_graph(wrong_closure: bool) -> LoopGraph {
    let side = PER_LAP / 4;
    let step = 4.0 / side as f64;
    let mut truth = Vec::with_capacity(2 * PER_LAP);
    let mut pose = Pose2::IDENTITY;
    for i in 0..2 * PER_LAP {
        truth.push(pose);
        let turn = if (i + 1) % side == 0 {
            std::f64::consts::FRAC_PI_2
        } else {
            0.0
        };
        pose = pose.compose(&Pose2::new(step, 0.0, turn));
    }
    let mut noise = rng::stream(0x0c0f, &[1]);
    let mut edges = Vec::new();
    let mut poses = vec![truth[0]];
    for i in 1..truth.len() {
        let m = truth[i - 1].between(&truth[i]);
        let m = Pose2::new(
            m.x + 0.02 * rng::standard_normal(&mut noise),
            m.y + 0.02 * rng::standard_normal(&mut noise),
            m.theta + 0.01 * rng::standard_normal(&mut noise),
        );
        poses.push(poses[i - 1].compose(&m));
        edges.push(GraphEdge {
            from: (i - 1) as u32,
            to: i as u32,
            measurement: m,
            information: ODOMETRY_INFO,
            robust: RobustKernel::None,
        });
    }
    for i in (0..PER_LAP).step_by(4) {
        let j = i + PER_LAP;
        edges.push(GraphEdge {
            from: i as u32,
            to: j as u32,
            measurement: truth[i].between(&truth[j]),
            information: LOOP_INFO,
            robust: RobustKernel::Huber(1.0),
        });
    }
    if wrong_closure {
        edges.push(GraphEdge {
            from: 5,
            to: (PER_LAP + 25) as u32,
            measurement: Pose2::IDENTITY,
            information: LOOP_INFO,
            robust: RobustKernel::Huber(1.0),
        });
    }
    let mut fixed = vec![false; poses.len()];
    fixed[0] = true;
    LoopGraph {
        truth,
        graph: PoseGraph {
            poses,
            fixed,
            edges,
        },
    }
}

/// Root-mean-square position error against the truth (node 0 is fixed at it: no alignment).
pub fn rms_error(poses: &[Pose2], truth: &[Pose2]) -> f64 {
    let s: f64 = poses
        .iter()
        .zip(truth)
        .map(|(p, t)| (p.x - t.x).powi(2) + (p.y - t.y).powi(2))
        .sum();
    (s / truth.len() as f64).sqrt()
}

fn optimizer(plugins: &dyn Plugins, name: &str) -> Result<Box<dyn Optimizer>, String> {
    match build(plugins, StageKind::Optimizer, name, 1)? {
        Stage::Optimizer(o) => Ok(o),
        _ => Err("not an optimizer".into()),
    }
}

fn solve(plugins: &dyn Plugins, name: &str, graph: &PoseGraph) -> Result<OptimizeReport, String> {
    let mut o = optimizer(plugins, name)?;
    match no_panic(|| o.optimize(&graph.view()))? {
        Ok(r) if r.poses.len() == graph.poses.len() => Ok(r),
        Ok(r) => Err(format!(
            "returned {} poses for a graph of {}",
            r.poses.len(),
            graph.poses.len()
        )),
        Err(e) => Err(format!("error: {e}")),
    }
}

pub(crate) fn checks(plugins: &dyn Plugins, name: &str) -> Vec<Check> {
    let mut out = Vec::new();
    let clean = loop_graph(false);
    let report = match solve(plugins, name, &clean.graph) {
        Ok(r) => r,
        Err(e) => return vec![Check::fail("optimises a loop graph", e)],
    };
    let fixed_kept = report.poses[0] == clean.graph.poses[0];
    out.push(Check::expect(
        "keeps fixed nodes fixed",
        fixed_kept,
        format!(
            "node 0 {} ({} poses returned)",
            if fixed_kept { "unchanged" } else { "moved" },
            report.poses.len()
        ),
    ));
    let view_after = PoseGraph {
        poses: report.poses.clone(),
        ..clean.graph.clone()
    };
    let (c0, c1) = (
        graph_cost(&clean.graph.view()).unwrap_or(f64::NAN),
        graph_cost(&view_after.view()).unwrap_or(f64::NAN),
    );
    out.push(Check::expect(
        "does not raise the cost",
        c1 <= c0 * (1.0 + 1e-9),
        format!("Σ ρ(eᵀΩe) {c0:.4} → {c1:.4}"),
    ));
    let (e0, e1) = (
        rms_error(&clean.graph.poses, &clean.truth),
        rms_error(&report.poses, &clean.truth),
    );
    out.push(Check::expect(
        "recovers a simulated loop",
        e1 <= 0.5 * e0 && e1 < 0.15,
        format!(
            "RMS position error {e0:.3} m → {e1:.3} m (2 laps, 80 nodes, 10 closures; must at \
             least halve and end below 0.15 m)"
        ),
    ));
    let wrong = loop_graph(true);
    out.push(match solve(plugins, name, &wrong.graph) {
        Ok(r) => {
            let e = rms_error(&r.poses, &wrong.truth);
            Check::expect(
                "contains a wrong closure",
                e < 0.15 && e <= 2.0 * e1 + 0.02,
                format!(
                    "RMS error {e:.3} m with one false closure under Huber(1) (clean: {e1:.3} m)"
                ),
            )
        }
        Err(e) => Check::fail("contains a wrong closure", e),
    });
    out.push(match solve(plugins, name, &clean.graph) {
        Ok(again) => {
            let same = again.poses.iter().zip(&report.poses).all(|(a, b)| {
                a.x.to_bits() == b.x.to_bits()
                    && a.y.to_bits() == b.y.to_bits()
                    && a.theta.to_bits() == b.theta.to_bits()
            });
            Check::expect(
                "same input, same answer",
                same,
                if same {
                    "a second instance returns bit-identical poses"
                } else {
                    "a second instance returns different poses for the same graph"
                },
            )
        }
        Err(e) => Check::fail("same input, same answer", e),
    });
    out.push(refuses_bad_graphs(plugins, name, &clean.graph));
    out
}

fn refuses_bad_graphs(plugins: &dyn Plugins, name: &str, good: &PoseGraph) -> Check {
    const NAME: &str = "refuses bad graphs";
    let mut dangling = good.clone();
    dangling.edges[0].to = 10_000;
    let mut nan = good.clone();
    nan.poses[3].x = f64::NAN;
    let mut short = good.clone();
    short.fixed.pop();
    let mut notes = Vec::new();
    for (what, g) in [
        ("an edge to a missing node", dangling),
        ("a NaN pose", nan),
        ("fewer fixed flags than poses", short),
    ] {
        let mut o = match optimizer(plugins, name) {
            Ok(o) => o,
            Err(e) => return Check::fail(NAME, e),
        };
        match no_panic(|| o.optimize(&g.view())) {
            Err(p) => return Check::fail(NAME, format!("{what}: {p}")),
            Ok(Ok(_)) => return Check::fail(NAME, format!("{what}: accepted without an error")),
            Ok(Err(e)) => notes.push(format!("{what}: \"{e}\"")),
        }
    }
    Check::pass(NAME, notes.join("; "))
}
