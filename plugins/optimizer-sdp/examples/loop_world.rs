//! Why `sdp_relaxation`'s result on a heavily weighted graph is (not) certified: the relaxation,
//! its rounding, Levenberg–Marquardt polishes with different stopping rules, and the staircase
//! from the rounded poses, each certified, on one g2o file (e.g. the `pose_graph.g2o` that
//! `slam run pipelines/cartographer.toml --input sim:loop --max-scans 300 --set
//! map_store.odometry_translation_weight=1e5 --set map_store.odometry_rotation_weight=1e5
//! --out DIR` writes).
//!
//! `cargo run --release -p optimizer-sdp --features sdp --example loop_world -- FILE`

use optimizer_sdp::{SdpRelaxation, SdpSettings};
use slam_core::stages::{Optimizer, PoseGraph};
use slam_core::{Pose2, stages::GraphEdge};

use slam_posegraph::certificate::{CertificateOptions, certify};
use slam_posegraph::io::read_graph;
use slam_posegraph::sesync::{chordal_weights, isotropic_graph};
use slam_posegraph::spa::{RotationError, SpaSettings, SparsePoseAdjustment};
use slam_posegraph::staircase::{StaircaseSettings, staircase};

fn report(label: &str, poses: &[Pose2], edges: &[GraphEdge]) {
    let c = certify(poses, edges, &CertificateOptions::default()).unwrap();
    println!(
        "{label}: F {:.6} certified {} gap {:.3e} (tolerance {:.3e}) λmin {:.3e} {}",
        c.objective,
        c.certified,
        c.gap,
        c.gap_tolerance,
        c.lambda_min,
        c.reason().unwrap_or_default()
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let file = std::env::args().nth(1).ok_or("usage: loop_world FILE")?;
    let read = read_graph(std::path::Path::new(&file))?;
    let mut graph = read.graph;
    graph.fixed = vec![false; graph.poses.len()];
    graph.fixed[0] = true;
    let weighted = chordal_weights(&graph.edges);
    let polish_graph = |poses: &[Pose2]| {
        isotropic_graph(&PoseGraph {
            poses: poses.to_vec(),
            fixed: graph.fixed.clone(),
            edges: weighted.clone(),
        })
    };
    for refine in [0, 20] {
        let mut sdp = SdpRelaxation::new(SdpSettings {
            refine_iterations: refine,
            ..SdpSettings::default()
        });
        let out = sdp.optimize(&graph.view())?;
        report(&format!("sdp, refine {refine}"), &out.poses, &weighted);
        if refine == 0 {
            for (label, ftol, gtol) in [
                ("LM ftol 1e-12", 1e-12, 1e-10),
                ("LM ftol 0, gtol 0", 0.0, 0.0),
            ] {
                let mut lm = SparsePoseAdjustment::new(SpaSettings {
                    max_iterations: 500,
                    function_tolerance: ftol,
                    gradient_tolerance: gtol,
                    parameter_tolerance: 0.0,
                    rotation_error: RotationError::Chordal,
                    ..SpaSettings::default()
                });
                let p = lm.optimize(&polish_graph(&out.poses).view())?;
                report(
                    &format!("sdp rounded + {label} ({} its)", p.iterations),
                    &p.poses,
                    &weighted,
                );
            }
            let st = staircase(
                &polish_graph(&out.poses).view(),
                &StaircaseSettings::default(),
            )?;
            report(
                &format!("sdp rounded + staircase (rank {})", st.rank),
                &st.report.poses,
                &weighted,
            );
        }
    }
    let st = staircase(
        &polish_graph(&graph.poses).view(),
        &StaircaseSettings::default(),
    )?;
    report("file poses + staircase", &st.report.poses, &weighted);
    Ok(())
}
