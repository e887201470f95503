//! The subcommands.

use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime};

use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use slam_core::{Pose2, StageKind};
use slam_host::Registry;
use slam_io::{BeamAngles, Detect, MapMode, ReadOptions};

use crate::PipelineArgs;
use crate::assemble::{build_stages, resolve_pipeline};
use crate::failure::Failure;
use crate::report::{self, Evaluation};

#[derive(Args, Clone, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    /// Log to read (ROS1 bag, ROS2 MCAP file or rosbag2 directory, CARMEN log, .gz too), or
    /// `sim`, `sim:WORLD`, `sim:CONFIG.toml` for the built-in simulator (the default).
    #[arg(long, short)]
    pub input: Option<String>,
    /// Output directory (created). Default: `out/<pipeline name>`.
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Seed of every random stream of the run.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// LaserScan topic (auto-detected when the log has one).
    #[arg(long)]
    pub scan_topic: Option<String>,
    /// Odometry topic (auto-detected when the log has one).
    #[arg(long)]
    pub odom_topic: Option<String>,
    /// Read only the first N scans.
    #[arg(long)]
    pub max_scans: Option<usize>,
    /// Read only the scans stamped START..END seconds after the log's first scan (either side
    /// may be empty: `..1345`, `1345..`); applied before --max-scans.
    #[arg(long, value_name = "START..END")]
    pub time_window: Option<slam_io::TimeWindow>,
    /// Reverse odometry increments whose reported speed is negative while the pose moves
    /// forward (FR079's odometry loses the direction of travel; docs/evaluation.md). `auto`
    /// (default): when most increments with a negative speed move forward; the flag alone
    /// means `on`.
    #[arg(long, value_name = "auto|on|off", default_value = "auto", num_args = 0..=1,
          require_equals = true, default_missing_value = "on")]
    pub odometry_direction_from_twist: Detect,
    /// Process scans and odometry in the order they were recorded (ROS1 header.seq, CARMEN
    /// file order), timed from their stamps read as delivery times, instead of sorted by
    /// stamp; outputs keep the scans' stamps (Intel's stamps are IPC delivery times;
    /// docs/evaluation.md). `auto` (default): when a scan is stamped later than the scan
    /// recorded after it; the flag alone means `on`.
    #[arg(long, value_name = "auto|on|off", default_value = "auto", num_args = 0..=1,
          require_equals = true, default_missing_value = "on")]
    pub acquisition_order: Detect,
    /// Ignore the scan stamps of a CARMEN log: scans in file order, each with the odometry
    /// its own line carries, on a clock synthesized from it. `auto` (default): when more than
    /// 10 % of consecutive scans repeat the stamp before them (corrected logs that print every
    /// stamp as 0; docs/evaluation.md); the flag alone means `on`.
    #[arg(long, value_name = "auto|on|off", default_value = "auto", num_args = 0..=1,
          require_equals = true, default_missing_value = "on")]
    pub ignore_stamps: Detect,
    /// Where 180- and 360-beam scans point: `carmen` places them 1° (0.5°) apart from −90°
    /// as CARMEN's front laser records them, `declared` as the log says; `auto` (default):
    /// CARMEN's when the log declares a converter's π/(n − 1) spread over ±90°
    /// (docs/evaluation.md).
    #[arg(long, value_name = "auto|declared|carmen", default_value = "auto")]
    pub beam_angles: BeamAngles,
    /// The laser's pose on the robot base, `X,Y,THETA` (m, m, rad), instead of what the input
    /// declares: for a log that does not say where its laser sits (Intel's laser is about
    /// 0.07 m ahead of its wheels; docs/cartographer.md). A note in run.json says so.
    #[arg(long, value_name = "X,Y,THETA", value_parser = parse_pose)]
    pub laser_offset: Option<Pose2>,
    /// Each scan was taken SECONDS before its stamp: odometry and time steps are read that
    /// much earlier; outputs keep the stamps. `auto` (default): estimated from the log by
    /// aligning the turns the scans see with the odometry's, and applied when at least 0.01 s
    /// and twice its standard error (ACES and FR079: about 0.09 and 0.14 s;
    /// docs/evaluation.md); 0 turns it off. run.json records the estimate.
    #[arg(
        long,
        value_name = "auto|SECONDS",
        default_value = "auto",
        allow_negative_numbers = true
    )]
    pub scan_delay: String,
    /// Evaluate against a relations file (Kümmerle et al. 2009), stored in run.json.
    #[arg(long)]
    pub relations: Option<PathBuf>,
    /// Evaluate against a ground-truth trajectory (TUM), stored in run.json. Simulated
    /// inputs are evaluated against their own ground truth. `recorded`: the robot poses the
    /// log's laser lines carry (a corrected CARMEN log's trajectory, another system's
    /// solution rather than independent ground truth).
    #[arg(long)]
    pub ground_truth: Option<PathBuf>,
    /// No progress bar and no summary line.
    #[arg(long, short)]
    pub quiet: bool,
    /// Print run.json's summary on stdout as JSON (also written to the output directory).
    #[arg(long)]
    pub json: bool,
    /// Inject the faults of this file into the input (odometry stalls, dropped scans, ...;
    /// docs/faults.md), seeded by --seed. Ground truth is left as it is; run.json notes say
    /// what was done.
    #[arg(long, value_name = "FILE.toml")]
    pub faults: Option<PathBuf>,
    /// map_server modes to write the map in besides the trinary `map.pgm`: `scale`
    /// (`map_scale.png`, grey 255·(1 − p), unknown transparent) and `raw` (`map_raw.pgm`,
    /// the occupancy percentage, 255 unknown); both keep the probabilities and load in ROS
    /// map_server and nav2's map_server.
    #[arg(long, value_name = "scale,raw", value_delimiter = ',', value_parser = parse_map_mode)]
    pub map_modes: Vec<MapMode>,
    /// Write the map store's state at the end of the run into FILE (docs/saved-state.md): the
    /// map, trajectory and, for the submap graph, its submaps, nodes and constraints, for a
    /// later `--continue`.
    #[arg(long, value_name = "FILE")]
    pub save_state: Option<PathBuf>,
    /// Start from the state in FILE (written by `--save-state` with a pipeline of the same map
    /// store and cell model) and extend it with this input: the first scan is matched from
    /// the saved last pose against the saved map (docs/saved-state.md).
    #[arg(long = "continue", value_name = "FILE")]
    pub continue_from: Option<PathBuf>,
}

fn parse_map_mode(s: &str) -> Result<MapMode, String> {
    MapMode::from_name(s)
        .ok_or_else(|| format!("'{s}' is not a map_server mode (trinary, scale, raw)"))
}

/// `--ground-truth` value that evaluates against the poses the log records with its scans.
pub const RECORDED_POSES: &str = "recorded";

/// `slam run`. The output directory is cleared of an earlier run's files before anything
/// else, and a run that fails there leaves a `run.json` that says so (`"status": "failed"`).
pub fn run(a: &RunArgs, verbose: bool) -> Result<(), Failure> {
    let provenance = report::Provenance::new(SystemTime::now());
    let mut out_dir = a.out.clone();
    if let Some(dir) = &out_dir {
        report::clear_outputs(dir)?;
    }
    let result = run_into(a, verbose, &provenance, &mut out_dir);
    if let (Err(f), Some(dir)) = (&result, &out_dir)
        && dir.is_dir()
    {
        // The error itself is what the user needs; a failure to record it is secondary.
        if let Err(e) = report::write_failed_run_json(dir, &provenance, f.message()) {
            eprintln!("warning: {e}");
        }
    }
    result
}

/// The run; `chosen_dir` is set to the output directory once it is known, for the failed
/// run.json.
fn run_into(
    a: &RunArgs,
    verbose: bool,
    provenance: &report::Provenance,
    chosen_dir: &mut Option<PathBuf>,
) -> Result<(), Failure> {
    let started = Instant::now();
    let (pipeline, registry) = resolve_pipeline(&a.pipeline, verbose)?;
    // Before anything runs, and whether or not --quiet: a warning says the run degenerates.
    print_warnings(&pipeline, verbose);
    require_files(&[
        ("--relations", a.relations.as_deref()),
        (
            "--ground-truth",
            a.ground_truth
                .as_deref()
                .filter(|g| g.as_os_str() != RECORDED_POSES),
        ),
    ])?;
    let out_dir = match chosen_dir.clone() {
        Some(d) => d,
        None => {
            let d = PathBuf::from("out").join(sanitize(&pipeline.name));
            report::clear_outputs(&d)?;
            *chosen_dir = Some(d.clone());
            d
        }
    };
    let read = ReadOptions {
        scan_topic: a.scan_topic.clone(),
        odom_topic: a.odom_topic.clone(),
        max_scans: a.max_scans,
        time_window: a.time_window,
        direction_from_twist: a.odometry_direction_from_twist,
        acquisition_order: a.acquisition_order,
        beam_angles: a.beam_angles,
        scan_delay: parse_scan_delay(&a.scan_delay).map_err(Failure::Usage)?,
        ignore_stamps: a.ignore_stamps,
    };
    let faults = match &a.faults {
        Some(f) => Some(slam_faults::FaultSpec::from_file(f).map_err(|e| e.to_string())?),
        None => None,
    };
    let mut input = crate::input::load(a.input.as_deref(), &read, a.seed, faults.as_ref())?;
    if a.ground_truth.as_deref() == Some(Path::new(RECORDED_POSES))
        && input.log.recorded_poses.is_empty()
    {
        return Err(Failure::Runtime(format!(
            "--ground-truth {RECORDED_POSES}: {} records no robot poses with its scans (CARMEN FLASER and ROBOTLASER1 lines do)",
            input.spec
        )));
    }
    if let Some(o) = a.laser_offset {
        let was = input.log.laser_offset;
        input.log.notes.push(format!(
            "laser offset ({}, {}, {} rad) from --laser-offset; the input declared ({}, {}, {} rad)",
            o.x, o.y, o.theta, was.x, was.y, was.theta
        ));
        input.log.laser_offset = o;
    }
    for note in &input.log.notes {
        if !a.quiet {
            eprintln!("note: {note}");
        }
    }
    let store_plugin = pipeline.stage(StageKind::MapStore).plugin.clone();
    let cell_plugin = pipeline.stage(StageKind::CellModel).plugin.clone();
    let pipeline_text = pipeline.to_toml_string();
    let loaded = match &a.continue_from {
        None => None,
        Some(path) => {
            let state = slam_state::read(path).map_err(Failure::Runtime)?;
            let name = path.display().to_string();
            state
                .check_family(&name, &store_plugin, &cell_plugin)
                .map_err(Failure::Runtime)?;
            let h = &state.header;
            let same = h.pipeline_hash == slam_state::pipeline_hash(&pipeline_text);
            input.log.notes.push(format!(
                "continued from {name}: map store `{}` {} of pipeline `{}` ({}), {} poses",
                h.store,
                h.store_version,
                h.pipeline_name,
                if same {
                    "the same settings".to_owned()
                } else {
                    format!("other settings, hash {}", h.pipeline_hash)
                },
                state.trajectory.len()
            ));
            Some(state)
        }
    };
    std::fs::create_dir_all(&out_dir).map_err(|e| format!("{}: {e}", out_dir.display()))?;
    let mut stages = build_stages(&pipeline, &registry, a.seed)?;

    let bar = if a.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(input.log.scans.len() as u64)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} {msg} [{bar:40}] {pos}/{len} scans, {per_sec}, eta {eta}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_message(pipeline.name.clone());
    let progress = |done: usize, _total: usize| {
        if done.is_multiple_of(16) {
            bar.set_position(done as u64);
        }
    };
    let t_run = Instant::now();
    let result = slam_engine::run_continuing(
        &input.log,
        &mut stages,
        loaded.as_ref().map(|s| s.store.as_slice()),
        Some(&progress),
    );
    bar.finish_and_clear();
    let mut output = result.map_err(|e| {
        let message = format!("{}: {e}", input.spec);
        if e.plugin_failed {
            Failure::Plugin(message)
        } else {
            Failure::Runtime(message)
        }
    })?;
    let run_wall = t_run.elapsed().as_secs_f64();

    // Evaluation against whatever ground truth is at hand.
    let mut evaluation = Evaluation::default();
    if let Some(r) = &a.relations {
        evaluation.add_relations(&output.trajectory, r, true, true, input.log.laser_offset)?;
    }
    let gt = match (&a.ground_truth, &input.ground_truth) {
        (Some(p), _) if p.as_os_str() == RECORDED_POSES => Some(input.log.recorded_poses.clone()),
        (Some(p), _) => Some(slam_io::read_tum(p).map_err(|e| e.to_string())?),
        (None, Some(gt)) => Some(gt.clone()),
        _ => None,
    };
    if let Some(gt) = &gt {
        // A run keeps its results even when RPE has no pairs (e.g. a very short input).
        if let Err(e) = evaluation.add_ground_truth(gt, &output.trajectory, 1.0)
            && evaluation.ate.is_none()
        {
            return Err(e.into());
        }
    }

    // The state is taken first and the stages are dropped before the outputs are rendered:
    // the store (every particle's map, or the submaps with their branch-and-bound stacks) is
    // then freed before the map's images exist, so the run's peak memory is not the store
    // and the images together. A state that fails to save is reported once the outputs are
    // written, so they are not lost.
    let saved = a.save_state.as_ref().map(|path| {
        save_state(
            path,
            &mut stages,
            &store_plugin,
            &cell_plugin,
            &pipeline,
            &pipeline_text,
        )
    });
    drop(stages);
    slam_core::memory::return_freed_memory();
    let map = output.map.take();
    let mut files = report::write_outputs(&out_dir, &output, map, gt.as_deref(), &a.map_modes)?;
    if let Some(graph) = &output.final_graph {
        let ids: Vec<i64> = (0..graph.poses.len() as i64).collect();
        slam_posegraph::io::write_g2o(&out_dir.join("pose_graph.g2o"), graph, &ids)
            .map_err(|e| e.to_string())?;
        files.push("pose_graph.g2o".to_owned());
    }
    saved.transpose()?;
    let summary = report::RunReport::new(
        provenance.clone(),
        &pipeline,
        &registry,
        a.seed,
        &input,
        &output,
        evaluation,
        run_wall,
        started,
        &files,
    );
    let span = summary.input.duration_s;
    report::write_run_json(&out_dir, &summary)?;
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?
        );
    }
    if !a.quiet {
        let mut line = format!(
            "{}: {} scans ({} processed) in {:.1} s, {:.1}x real time",
            pipeline.name,
            output.scans,
            output.processed_scans,
            run_wall,
            if run_wall > 0.0 {
                span / run_wall
            } else {
                f64::INFINITY
            },
        );
        if let Some(r) = &summary.evaluation.relations_freiburg {
            line += &format!(", relations error {:.4} m", r.translation_abs.mean);
        }
        if let Some(ate) = &summary.evaluation.ate {
            line += &format!(", ATE RMSE {:.4} m", ate.translation.rmse);
        }
        line += &format!("; results in {}", out_dir.display());
        eprintln!("{line}");
    }
    Ok(())
}

/// Writes the map store's state (`--save-state`) as slam_state's versioned file.
fn save_state(
    path: &Path,
    stages: &mut slam_engine::Stages,
    store_plugin: &str,
    cell_plugin: &str,
    pipeline: &slam_pipeline::ResolvedPipeline,
    pipeline_text: &str,
) -> Result<(), Failure> {
    let store = &mut stages.map_store;
    let label = format!("map store plugin `{store_plugin}`");
    let content = slam_engine::guarded(&label, || store.save_state())
        .map_err(|e| Failure::Runtime(format!("--save-state {}: {e}", path.display())))?;
    let best = store.best();
    let trajectory = store.trajectory(best);
    let output_grid = slam_core::grid::GridState::of_view(&store.output_grid(best));
    let state = slam_state::SavedState {
        header: slam_state::StateHeader {
            pipeline_hash: slam_state::pipeline_hash(pipeline_text),
            pipeline_name: pipeline.name.clone(),
            pipeline: pipeline_text.to_owned(),
            store: store_plugin.to_owned(),
            store_version: pipeline.stage(StageKind::MapStore).info.version.clone(),
            cell_model: cell_plugin.to_owned(),
            written_by: format!("slam {}", crate::version()),
        },
        output_grid,
        trajectory,
        store: content,
    };
    slam_state::write(path, &state).map_err(|e| Failure::Runtime(format!("--save-state: {e}")))
}

fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

pub fn check(a: &PipelineArgs, verbose: bool) -> Result<(), String> {
    let (pipeline, registry) = resolve_pipeline(a, verbose)?;
    print_warnings(&pipeline, verbose);
    // Building the stages also checks what parameter specs alone cannot: that the stages
    // fit together, and that every plugin constructs.
    build_stages(&pipeline, &registry, 0)?;
    print!("{}", pipeline.to_toml_string());
    match pipeline.warnings.len() {
        0 => eprintln!("{}: ok", a.pipeline.display()),
        n => eprintln!(
            "{}: ok, with {n} warning{} (above)",
            a.pipeline.display(),
            if n == 1 { "" } else { "s" }
        ),
    }
    Ok(())
}

/// The pipeline's warnings on stderr, one line each (docs/compatibility.md), and with
/// `--verbose` its notes.
pub fn print_warnings(pipeline: &slam_pipeline::ResolvedPipeline, verbose: bool) {
    for w in &pipeline.warnings {
        eprintln!("warning: {w}");
    }
    if verbose {
        for n in &pipeline.notes {
            eprintln!("note: {n}");
        }
    }
}

#[derive(Args, Clone, Debug)]
pub struct PluginsArgs {
    /// Also load this plugin library (repeatable).
    #[arg(long = "library", value_name = "PATH")]
    pub libraries: Vec<PathBuf>,
    /// Machine-readable: a JSON array of plugins with their parameters.
    #[arg(long)]
    pub json: bool,
}

pub fn plugins(a: &PluginsArgs, verbose: bool) -> Result<(), String> {
    let mut registry = Registry::with_builtins();
    for l in &a.libraries {
        registry
            .load_library(l, verbose)
            .map_err(|e| e.to_string())?;
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&plugins_json(&registry)).map_err(|e| e.to_string())?
        );
        return Ok(());
    }
    for kind in StageKind::ALL {
        println!("[{}]  ({kind})", kind.table());
        let mut list: Vec<_> = registry.plugins().filter(|(i, _)| i.kind == kind).collect();
        list.sort_by(|a, b| a.0.name.cmp(&b.0.name));
        for (info, origin) in list {
            println!(
                "  {} {}  ({origin})  {}",
                info.name, info.version, info.summary
            );
            for p in &info.params {
                let range = match (p.min, p.max) {
                    (Some(lo), Some(hi)) => format!(" [{lo}, {hi}]"),
                    _ => String::new(),
                };
                let choices = if p.choices.is_empty() {
                    String::new()
                } else {
                    format!(" {{{}}}", p.choices.join(", "))
                };
                println!(
                    "      {} = {}  ({}{range}{choices})  {}",
                    p.name,
                    p.default,
                    p.kind,
                    p.doc.replace('\n', " ")
                );
            }
        }
        println!();
    }
    print_loop_closure(&registry);
    Ok(())
}

/// The loop-closure role as `slam plugins` lists it: which stores take it, its keys and its
/// default.
fn print_loop_closure(registry: &Registry) {
    use slam_core::params::Params;
    let table = slam_pipeline::LOOP_CLOSURE;
    let mut stores: Vec<&str> = registry
        .plugins()
        .filter(|(i, _)| {
            i.capabilities
                .get(slam_core::capabilities::Capability::ClosesLoops)
                == Some(true)
        })
        .map(|(i, _)| i.name.as_str())
        .collect();
    stores.sort_unstable();
    println!(
        "[{table}]  (loop closure: the constraint search of the map stores that close loops: {})",
        stores.join(", ")
    );
    println!(
        "  steps: one [[{table}.steps]] table per scan matcher above (any but the chain): steps.0 searches from the node's pose, its score gated by min_score; every later step refines from the pose before. Default: branch_and_bound (score_tolerance 0), then least_squares (20 / 10 / 1, 10 iterations)"
    );
    for p in slam_core::loop_closure::LoopClosureParams::specs() {
        let range = match (p.min, p.max) {
            (Some(lo), Some(hi)) => format!(" [{lo}, {hi}]"),
            _ => String::new(),
        };
        println!(
            "      {} = {}  ({}{range})  {}",
            p.name,
            p.default,
            p.kind,
            p.doc.replace('\n', " ")
        );
    }
    println!();
}

#[derive(Copy, Clone, Debug, ValueEnum)]
pub enum VariantArg {
    Freiburg,
    Cartographer,
    Both,
}

#[derive(Copy, Clone, Debug, ValueEnum)]
pub enum AlignArg {
    None,
    Origin,
    Se2,
    Sim2,
    Scale,
}

impl From<AlignArg> for slam_eval::Alignment {
    fn from(a: AlignArg) -> Self {
        use slam_eval::Alignment::*;
        match a {
            AlignArg::None => None,
            AlignArg::Origin => Origin,
            AlignArg::Se2 => Rigid,
            AlignArg::Sim2 => Similarity,
            AlignArg::Scale => ScaleOnly,
        }
    }
}

#[derive(Args, Clone, Debug)]
#[command(group(clap::ArgGroup::new("reference").required(true).args(["relations", "ground_truth"])))]
pub struct EvalArgs {
    /// Trajectory to evaluate (TUM format).
    #[arg(long)]
    pub trajectory: PathBuf,
    /// Relations file (Kümmerle et al. 2009).
    #[arg(long)]
    pub relations: Option<PathBuf>,
    /// Ground-truth trajectory (TUM format) for ATE and RPE.
    #[arg(long)]
    pub ground_truth: Option<PathBuf>,
    /// Which relations-metric variant.
    #[arg(long, value_enum, default_value_t = VariantArg::Both)]
    pub variant: VariantArg,
    /// RPE delta in metres of travel.
    #[arg(long, default_value_t = 1.0)]
    pub rpe_delta: f64,
    /// How the trajectory is aligned to the ground truth before ATE (evo's flags): `se2`
    /// (default; evo `--align`, the TUM tool's Horn alignment: a SLAM trajectory's frame is
    /// arbitrary, its scale is not), `sim2` (evo `--align --correct_scale`), `origin` (evo
    /// `--align_origin`), `scale` (evo `--correct_scale`), `none`. RPE is unchanged by a rigid
    /// alignment; `sim2` and `scale` also rescale it. Relations need no alignment.
    #[arg(long, value_enum, default_value_t = AlignArg::Se2, requires = "ground_truth")]
    pub align: AlignArg,
    /// Fit the alignment on the first N matched poses only (evo `--n_to_align`).
    #[arg(long, value_name = "N", requires = "ground_truth", value_parser = clap::value_parser!(u64).range(1..))]
    pub align_first: Option<u64>,
    /// The laser's pose on the robot base, `X,Y,THETA` (m, m, rad): relations are motions of
    /// the laser, the trajectory's poses are of the base. Default: the `input.laser_offset`
    /// of the `run.json` beside the trajectory, else none.
    #[arg(long, value_name = "X,Y,THETA", value_parser = parse_pose)]
    pub laser_offset: Option<Pose2>,
    /// Machine-readable output.
    #[arg(long)]
    pub json: bool,
}

/// `--scan-delay`: `None` (auto) estimates it from the log. Parsed here rather than by clap,
/// so that a bad value is one line like every other input error.
fn parse_scan_delay(s: &str) -> Result<Option<f64>, String> {
    if s == "auto" {
        return Ok(None);
    }
    match s.parse::<f64>() {
        Ok(d) if d.is_finite() => Ok(Some(d)),
        _ => Err(format!(
            "--scan-delay {s}: expected auto or a finite number of seconds"
        )),
    }
}

pub(crate) fn parse_pose(s: &str) -> Result<Pose2, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("`{s}`: {e}; expected X,Y,THETA"))?;
    match v[..] {
        [x, y, theta] if v.iter().all(|x| x.is_finite()) => Ok(Pose2::new(x, y, theta)),
        _ => Err(format!("`{s}`: expected three finite numbers X,Y,THETA")),
    }
}

/// The laser offset a run recorded in the `run.json` beside `trajectory`, if there is one.
fn recorded_laser_offset(trajectory: &Path) -> Result<Option<Pose2>, String> {
    let json = trajectory.with_file_name("run.json");
    let Ok(text) = std::fs::read_to_string(&json) else {
        return Ok(None);
    };
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", json.display()))?;
    laser_offset_in(&v, &json)
}

/// `input.laser_offset` of a parsed `run.json` (read from `path`), if it has one.
pub fn laser_offset_in(run_json: &serde_json::Value, path: &Path) -> Result<Option<Pose2>, String> {
    let o = &run_json["input"]["laser_offset"];
    if o.is_null() {
        return Ok(None);
    }
    serde_json::from_value(o.clone())
        .map(Some)
        .map_err(|e| format!("{}: input.laser_offset: {e}", path.display()))
}

/// Refuses, before any work, files named on the command line that are not there.
fn require_files(files: &[(&str, Option<&Path>)]) -> Result<(), String> {
    for (flag, path) in files {
        if let Some(p) = path
            && !p.exists()
        {
            return Err(slam_core::datasets::missing_file(flag, p));
        }
    }
    Ok(())
}

pub fn eval(a: &EvalArgs) -> Result<(), String> {
    require_files(&[
        ("--trajectory", Some(&a.trajectory)),
        ("--relations", a.relations.as_deref()),
        ("--ground-truth", a.ground_truth.as_deref()),
    ])?;
    let traj = slam_io::read_tum(&a.trajectory).map_err(|e| e.to_string())?;
    let mut ev = Evaluation::default();
    if let Some(r) = &a.relations {
        let freiburg = matches!(a.variant, VariantArg::Freiburg | VariantArg::Both);
        let cartographer = matches!(a.variant, VariantArg::Cartographer | VariantArg::Both);
        let offset = match a.laser_offset {
            Some(o) => o,
            None => recorded_laser_offset(&a.trajectory)?.unwrap_or_default(),
        };
        ev.add_relations(&traj, r, freiburg, cartographer, offset)?;
    }
    if let Some(g) = &a.ground_truth {
        let gt = slam_io::read_tum(g).map_err(|e| e.to_string())?;
        ev.add_ground_truth_aligned(
            &gt,
            &traj,
            a.rpe_delta,
            a.align.into(),
            a.align_first.map(|n| n as usize),
        )?;
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&ev).map_err(|e| e.to_string())?
        );
    } else {
        for r in [&ev.relations_freiburg, &ev.relations_cartographer]
            .into_iter()
            .flatten()
        {
            println!("{r}\n");
        }
        if let Some(ate) = &ev.ate {
            println!("{ate}\n");
        }
        if let Some(rpe) = &ev.rpe {
            println!("{rpe}");
        }
    }
    Ok(())
}

/// `slam plugins --json`: every plugin, in stage order then by name, with its parameters
/// (defaults and ranges as `slam check` applies them).
fn plugins_json(registry: &Registry) -> serde_json::Value {
    let mut list: Vec<_> = registry.plugins().collect();
    list.sort_by_key(|(i, _)| {
        (
            StageKind::ALL.iter().position(|k| *k == i.kind),
            i.name.clone(),
        )
    });
    let plugins: Vec<serde_json::Value> = list
        .into_iter()
        .map(|(info, origin)| {
            let params: Vec<serde_json::Value> = info
                .params
                .iter()
                .map(|p| {
                    serde_json::json!({
                        "name": p.name,
                        "type": p.kind.to_string(),
                        "default": report::json_value(&p.default),
                        "min": p.min,
                        "max": p.max,
                        "choices": p.choices,
                        "doc": p.doc,
                    })
                })
                .collect();
            serde_json::json!({
                "stage": info.kind.table(),
                "name": info.name,
                "version": info.version,
                "origin": origin.to_string(),
                "summary": info.summary,
                "params": params,
            })
        })
        .collect();
    serde_json::Value::Array(plugins)
}
