//! Time, memory and result of the `sdp_relaxation` optimizer on prefixes of a pose-graph file,
//! next to chordal initialisation + `sparse_pose_adjustment` (the certified local solve).
//!
//! `cargo run --release -p optimizer-sdp --example sdp_sizes -- FILE N`
//! prints one line: file, nodes, edges, F (SDP), F (local), relative difference, certified
//! (gap), SDP seconds (relaxation + rounding + refinement), local seconds, peak RSS in MiB.
//! Run one size per process so that the peak RSS is that size's.

use optimizer_sdp::{SdpRelaxation, SdpSettings};
use slam_posegraph::certificate::CertificateOptions;
use slam_posegraph::io::{prefix, read_graph};
use slam_posegraph::solve::{Init, Objective, solve};
use slam_posegraph::spa::{RotationError, SpaSettings, SparsePoseAdjustment};

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kib| kib / 1024.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let [_, file, n] = args.as_slice() else {
        return Err("usage: sdp_sizes FILE NODES".into());
    };
    let n: usize = n.parse()?;
    let read = read_graph(std::path::Path::new(file))?;
    let graph = prefix(&read.graph, n);
    let cert = CertificateOptions::default();
    let mut spa = SparsePoseAdjustment::new(SpaSettings {
        rotation_error: RotationError::Chordal,
        max_iterations: 500,
        function_tolerance: 1e-12,
        parameter_tolerance: 0.0,
        ..SpaSettings::default()
    });
    let local = solve(
        &graph,
        false,
        Init::Chordal,
        Objective::SeSync,
        &mut spa,
        Some(&cert),
    )?;
    let mut sdp = SdpRelaxation::new(SdpSettings {
        max_nodes: usize::MAX,
        ..SdpSettings::default()
    });
    let out = solve(
        &graph,
        false,
        Init::Odometry,
        Objective::SeSync,
        &mut sdp,
        Some(&cert),
    )?;
    let sdp_seconds = out.solve_seconds;
    let c = out.certificate.expect("certified above");
    if std::env::var_os("SDP_DEBUG").is_some() {
        let iso = slam_posegraph::sesync::isotropic_graph(&graph);
        let raw = sdp.relax(&iso.view())?;
        let f_raw = slam_posegraph::sesync::objective(&raw.poses, &graph.edges)?;
        eprintln!(
            "bound {:.9} status {} iterations {} F(rounded) {:.9} cone {}",
            raw.relaxation_bound, raw.status, raw.iterations, f_raw, raw.cone_order
        );
    }
    let name = std::path::Path::new(file)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    println!(
        "{name} {} {} {:.6} {:.6} {:+.1e} {} ({:.1e}) {:.2} {:.2} {:.0}",
        graph.poses.len(),
        graph.edges.len(),
        out.f,
        local.f,
        (out.f - local.f) / local.f,
        if c.certified { "yes" } else { "no" },
        c.gap,
        sdp_seconds,
        local.init_seconds + local.solve_seconds,
        peak_rss_mib()
    );
    Ok(())
}
