//! `slam optimize`: optimise a pose-graph file with any optimizer plugin and certify the result.

use std::path::PathBuf;

use clap::Args;
use slam_core::StageKind;
use slam_core::params::{ParamKind, ParamValue, ParamValues};
use slam_core::stages::PoseGraph;
use slam_host::Registry;
use slam_pipeline::{PluginCatalog, ResolvedStage};
use slam_posegraph::certificate::CertificateOptions;
use slam_posegraph::io::{read_graph, write_g2o};
use slam_posegraph::robust::{
    EdgeClass, Kernels, inject_outliers, loop_closures, outlier_precision_recall,
    rms_position_error,
};
use slam_posegraph::solve::{Init, Objective, solve, solve_robust};

#[derive(Args, Clone, Debug)]
pub struct OptimizeArgs {
    /// Pose graph: g2o (`VERTEX_SE2`/`EDGE_SE2`) or TORO (`VERTEX2`/`EDGE2`).
    pub graph: PathBuf,
    /// Optimizer plugin (built-in or from `--plugin-lib`).
    #[arg(long, default_value = "sparse_pose_adjustment")]
    pub optimizer: String,
    /// Set an optimizer parameter `key=value` (repeatable). Presets where the optimizer has the
    /// parameter: `rotation_error=chordal` for the se-sync objective, `max_iterations=500`,
    /// `function_tolerance=1e-12`, `parameter_tolerance=0` (a certificate needs a tightly
    /// converged result).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Load optimizer plugins from this library (repeatable).
    #[arg(long = "plugin-lib", value_name = "FILE")]
    pub plugin_libs: Vec<PathBuf>,
    /// Initial guess: chordal, odometry or file.
    #[arg(long, default_value = "chordal")]
    pub init: String,
    /// Objective the optimizer minimises: se-sync (F, isotropic weights) or g2o (χ²).
    #[arg(long, default_value = "se-sync")]
    pub objective: String,
    /// Robust kernel, `[CLASS=]K` (repeatable, one per class): CLASS is odometry (edges
    /// between consecutive nodes) or loop-closure (the others; the default for a bare K), K
    /// none, huber[:c], cauchy[:c], gm[:c] (Geman–McClure; IRLS in the optimizer), gnc[:c] or
    /// gnc-gm[:c] (graduated non-convexity with truncated least squares or Geman–McClure
    /// around the optimizer); c on the whitened residual norm. With a kernel on the loop
    /// closures the initialiser uses the odometry edges only.
    #[arg(long = "kernel", value_name = "[CLASS=]K")]
    pub kernels: Vec<String>,
    /// Which edges a bare `--kernel K` applies to: loop-closures or all.
    #[arg(long, default_value = "loop-closures")]
    pub kernel_edges: String,
    /// Add this fraction (of the edge count) of random wrong loop closures before solving,
    /// and report the RMS position error against the least-squares optimum of the clean graph.
    #[arg(long, value_name = "FRACTION")]
    pub inject_outliers: Option<f64>,
    /// Seed of `--inject-outliers`.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Skip the optimality certificate.
    #[arg(long)]
    pub no_certify: bool,
    /// Optimised graph to write (g2o). Refused when it is the input graph, unless `--force`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Let `--out` overwrite the input graph.
    #[arg(long)]
    pub force: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Parameter values of `info` with `key=value` overrides applied and checked.
fn optimizer_params(
    specs: &[slam_core::params::ParamSpec],
    overrides: &[String],
    objective: Objective,
) -> Result<ParamValues, String> {
    let mut values = ParamValues::defaults(specs);
    // Presets, for the optimizers that have these parameters: SE-Sync's rotation term is
    // chordal, and a certificate needs a tightly converged stationary point (the pipeline
    // defaults, Cartographer's 50 iterations and Ceres's tolerances, stop earlier: on ais2klinik
    // the relative decrease falls below 1e-10 while the duality gap is still 7e-4).
    let mut preset = |name: &str, v: ParamValue| {
        if specs.iter().any(|s| s.name == name && s.kind == v.kind()) {
            values.0.insert(name.into(), v);
        }
    };
    if objective == Objective::SeSync {
        preset("rotation_error", ParamValue::Str("chordal".into()));
    }
    preset("max_iterations", ParamValue::Int(500));
    preset("function_tolerance", ParamValue::Float(1e-12));
    preset("parameter_tolerance", ParamValue::Float(0.0));
    for o in overrides {
        let (key, raw) = o
            .split_once('=')
            .ok_or_else(|| format!("--set {o}: expected KEY=VALUE"))?;
        let spec = specs
            .iter()
            .find(|s| s.name == key.trim())
            .ok_or_else(|| format!("--set {o}: the optimizer has no parameter `{key}`"))?;
        let raw = raw.trim();
        let bad = || format!("--set {o}: expected {}", spec.kind);
        let v = match spec.kind {
            ParamKind::Float => ParamValue::Float(raw.parse().map_err(|_| bad())?),
            ParamKind::Int => ParamValue::Int(raw.parse().map_err(|_| bad())?),
            ParamKind::Bool => ParamValue::Bool(raw.parse().map_err(|_| bad())?),
            ParamKind::Str => ParamValue::Str(raw.trim_matches('"').to_owned()),
        };
        spec.check(&v).map_err(|e| format!("--set {o}: {e}"))?;
        values.0.insert(spec.name.clone(), v);
    }
    Ok(values)
}

/// Refuses an `--out` that names the input graph (through any path spelling or link): the
/// optimised graph would replace the data it came from.
fn check_out_path(a: &OptimizeArgs) -> Result<(), String> {
    let Some(out) = &a.out else { return Ok(()) };
    if a.force {
        return Ok(());
    }
    let input = std::fs::canonicalize(&a.graph)
        .map_err(|e| format!("cannot read {}: {e}", a.graph.display()))?;
    // A file that does not exist yet is not the input; a directory part that does not exist
    // cannot hold it either.
    if let Ok(out_canon) = std::fs::canonicalize(out)
        && out_canon == input
    {
        return Err(format!(
            "--out {} is the input graph {}: refusing to overwrite it (add --force to do so)",
            out.display(),
            a.graph.display()
        ));
    }
    Ok(())
}

pub fn optimize(a: &OptimizeArgs, verbose: bool) -> Result<(), String> {
    let init = Init::parse(&a.init).map_err(|e| e.to_string())?;
    if let Some(f) = a.inject_outliers
        && !(f.is_finite() && (0.0..=1.0).contains(&f))
    {
        return Err(format!(
            "--inject-outliers {f}: expected a fraction of the edge count in [0, 1]"
        ));
    }
    let all_edges = match a.kernel_edges.as_str() {
        "loop-closures" => false,
        "all" => true,
        other => {
            return Err(format!(
                "--kernel-edges `{other}`: expected loop-closures or all"
            ));
        }
    };
    let kernels =
        Kernels::parse_items(&a.kernels, all_edges).map_err(|e| format!("--kernel: {e}"))?;
    check_out_path(a)?;
    let objective = Objective::parse(&a.objective).map_err(|e| e.to_string())?;
    let mut registry = Registry::with_builtins();
    for lib in &a.plugin_libs {
        registry
            .load_library(lib, verbose)
            .map_err(|e| e.to_string())?;
    }
    let info = registry
        .find(StageKind::Optimizer, &a.optimizer)
        .ok_or_else(|| {
            format!(
                "unknown optimizer plugin `{}` (available: {})",
                a.optimizer,
                registry.names(StageKind::Optimizer).join(", ")
            )
        })?;
    let params = optimizer_params(&info.params, &a.overrides, objective)?;
    let stage = ResolvedStage {
        kind: StageKind::Optimizer,
        plugin: a.optimizer.clone(),
        library: None,
        info,
        params,
        host: Default::default(),
    };
    let slam_core::Stage::Optimizer(mut optimizer) =
        registry.create(&stage, 0).map_err(|e| e.to_string())?
    else {
        return Err(format!("plugin `{}` is not an optimizer", a.optimizer));
    };
    let file = read_graph(&a.graph).map_err(|e| e.to_string())?;
    if let Some(line) = file.unterminated_line {
        eprintln!(
            "warning: {}:{line}: the file does not end with a newline; if it was cut short, the last number of this line was read shorter than written",
            a.graph.display()
        );
    }
    let cert = (!a.no_certify).then(CertificateOptions::default);
    let (graph, injected) = match a.inject_outliers {
        Some(f) => {
            let (g, added) = inject_outliers(&file.graph, f, a.seed)
                .map_err(|e| format!("--inject-outliers: {e}"))?;
            (g, Some(added))
        }
        None => (file.graph.clone(), None),
    };
    let is_loop_closure = loop_closures(&graph.edges);
    // GNC's candidates: the edges of the classes that use it.
    let candidates: Vec<bool> = is_loop_closure
        .iter()
        .map(|&lc| kernels.get(EdgeClass::of(lc)).gnc().is_some())
        .collect();
    let out = solve_robust(
        &graph,
        file.has_vertices,
        init,
        objective,
        optimizer.as_mut(),
        cert.as_ref(),
        &kernels,
        &is_loop_closure,
    )
    .map_err(|e| e.to_string())?;
    // Against the clean graph's least-squares optimum (chordal start, same optimizer).
    let outliers = match &injected {
        Some(added) => {
            let clean = solve(
                &file.graph,
                file.has_vertices,
                Init::Chordal,
                objective,
                optimizer.as_mut(),
                None,
            )
            .map_err(|e| format!("clean graph: {e}"))?;
            let rms = rms_position_error(&out.poses, &clean.poses);
            let decisions = out.gnc.as_ref().map(|g| {
                let rejected: Vec<bool> = g.inliers.iter().map(|k| !k).collect();
                let (precision, recall) = outlier_precision_recall(&rejected, added);
                let kept_true = g
                    .inliers
                    .iter()
                    .zip(added)
                    .zip(&candidates)
                    .filter(|((k, t), c)| **c && !**t && **k)
                    .count();
                let true_inliers = added
                    .iter()
                    .zip(&candidates)
                    .filter(|(t, c)| **c && !**t)
                    .count();
                let inlier_recall = if true_inliers > 0 {
                    kept_true as f64 / true_inliers as f64
                } else {
                    1.0
                };
                serde_json::json!({
                    "rejected": rejected.iter().filter(|r| **r).count(),
                    "outlier_precision": precision,
                    "outlier_recall": recall,
                    "inlier_recall": inlier_recall,
                })
            });
            Some(serde_json::json!({
                "added": added.iter().filter(|x| **x).count(),
                "seed": a.seed,
                "rms_position_error_m": rms,
                "clean_F": clean.f,
                "decisions": decisions,
            }))
        }
        None => None,
    };
    if let Some(path) = &a.out {
        let g = PoseGraph {
            poses: out.poses.clone(),
            ..graph.clone()
        };
        // Injected edges join existing nodes: the ids are the file's.
        write_g2o(path, &g, &file.ids).map_err(|e| e.to_string())?;
    }
    let certificate_scope = if kernels.has_m_estimator() {
        "none: the certificate is for the least-squares objective, not a robust one"
    } else if out.gnc.is_some() {
        "least-squares objective F on the inlier subgraph GNC kept"
    } else {
        "least-squares objective F on every edge"
    };
    let classes: serde_json::Map<String, serde_json::Value> = out
        .classes
        .iter()
        .map(|c| {
            (
                c.class.name().to_owned(),
                serde_json::json!({
                    "kernel": c.kernel.to_string(),
                    "edges": c.edges,
                    "max_whitened_residual": c.max_residual_sq.sqrt(),
                    "down_weighted": c.down_weighted,
                    "rejected": c.rejected,
                }),
            )
        })
        .collect();
    let certificate = out.certificate.map(|c| {
        serde_json::json!({
            "certified": c.certified,
            "psd": c.psd,
            "dual_bound": c.dual_bound,
            "gap": c.gap,
            "lambda_min": c.lambda_min,
            "shift": c.shift,
            "gap_tolerance": c.gap_tolerance,
            "suboptimality_bound": c.suboptimality_bound,
            "reason": c.reason(),
        })
    });
    let gnc = out.gnc.as_ref().map(|g| {
        serde_json::json!({
            "iterations": g.iterations,
            "inner_iterations": g.inner_iterations,
            "mu": g.mu,
            "kept": g.inliers.iter().filter(|k| **k).count(),
            "rejected": g.inliers.iter().filter(|k| !**k).count(),
        })
    });
    let report = serde_json::json!({
        "graph": a.graph.display().to_string(),
        "nodes": graph.poses.len(),
        "edges": graph.edges.len(),
        "optimizer": a.optimizer,
        "kernel": kernels_label(&kernels),
        "classes": classes,
        "init": a.init,
        "objective": a.objective,
        "F_initial": out.f_initial,
        "F": out.f,
        "chi2_initial": out.chi2_initial,
        "chi2": out.chi2,
        "iterations": out.iterations,
        "converged": out.converged,
        "seconds": {
            "init": out.init_seconds,
            "solve": out.solve_seconds,
            "certify": out.certify_seconds,
            "total": out.total_seconds(),
        },
        "certificate": certificate,
        "certificate_scope": certificate_scope,
        "gnc": gnc,
        "outliers": outliers,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report).expect("json"));
    } else {
        let cert = match out.certificate {
            Some(c) => match c.reason() {
                None => format!(
                    "certified (gap {:.3e}, λmin {:.3e}, F − F* ≤ {:.2e})",
                    c.gap, c.lambda_min, c.suboptimality_bound
                ),
                Some(why) => format!("NOT certified: {why}"),
            },
            None if a.no_certify => "not checked".into(),
            None => format!("certificate: {certificate_scope}"),
        };
        let cert = match (&out.gnc, out.certificate) {
            (Some(_), Some(_)) => format!("{cert} [{certificate_scope}]"),
            _ => cert,
        };
        for c in &out.classes {
            println!(
                "{} edges: {} with kernel {}; largest whitened residual {:.3}; {} down-weighted below ½{}",
                c.class.name(),
                c.edges,
                c.kernel,
                c.max_residual_sq.sqrt(),
                c.down_weighted,
                c.rejected
                    .map(|r| format!("; GNC rejected {r}"))
                    .unwrap_or_default()
            );
        }
        if let Some(g) = &out.gnc {
            println!(
                "GNC: {} outer iterations, kept {} of {} edges",
                g.iterations,
                g.inliers.iter().filter(|k| **k).count(),
                g.inliers.len()
            );
        }
        if let Some(o) = &outliers {
            println!("outliers: {o}");
        }
        println!(
            "{}: {} nodes, {} edges; F {:.6} → {:.6}, χ² {:.6} → {:.6}; {} iterations{}; {:.3} s; {cert}",
            a.graph.display(),
            graph.poses.len(),
            graph.edges.len(),
            out.f_initial,
            out.f,
            out.chi2_initial,
            out.chi2,
            out.iterations,
            if out.converged {
                ""
            } else {
                " (not converged)"
            },
            out.total_seconds(),
        );
    }
    Ok(())
}

/// The kernels as the report names them: "none", the loop closures' kernel alone (the old
/// single-kernel spelling), or "odometry=K, loop-closure=K".
fn kernels_label(k: &Kernels) -> String {
    use slam_posegraph::robust::Kernel;
    match (k.odometry, k.loop_closure) {
        (Kernel::None, Kernel::None) => "none".into(),
        (Kernel::None, lc) => lc.to_string(),
        (o, lc) => format!("odometry={o}, loop-closure={lc}"),
    }
}
