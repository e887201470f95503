//! The six constructed stages of a pipeline, and the checks that they fit together.

use slam_core::params::ParamValues;
use slam_core::stages::{CellLayout, CellModel, Fusion, MapStore, Optimizer, ScanMatcher, Tracker};
use slam_core::{Stage, StageKind};

use crate::guard::{EngineError, guarded};

/// The six constructed stages of a pipeline, with the names of their plugins.
pub struct Stages {
    pub tracker: Box<dyn Tracker>,
    pub scan_matcher: Box<dyn ScanMatcher>,
    pub cell_model: Box<dyn CellModel>,
    pub fusion: Box<dyn Fusion>,
    pub map_store: Box<dyn MapStore>,
    pub optimizer: Box<dyn Optimizer>,
    /// Plugin name per stage, in [`StageKind::ALL`] order, for error messages.
    pub plugin_names: [String; 6],
    /// `[optimizer] certify`: certify every optimisation's result (see [`OptimizationCertificate`]).
    pub certify: bool,
    /// `[optimizer] fallback`: the plugin's name and instance, run when a result is not certified.
    pub fallback: Option<(String, Box<dyn Optimizer>)>,
    /// `[scan_matcher] retry_below`: a match scoring below this fraction of the run's recent
    /// median best score is retried from other motion guesses (`retry.rs`); 0 turns it off.
    pub retry_below: f64,
    /// `[scan_matcher] retry_after_odometry_gap` (s): an interval with an end interpolated
    /// across a longer odometry gap is doubted and retried like an implausible increment;
    /// 0 turns it off.
    pub retry_after_odometry_gap: f64,
    /// `[scan_matcher] range_limit` (m): the run's range cap, applied to every scan before
    /// any stage sees it ([`slam_core::Scan::limit_range`]).
    pub range_limit: f64,
}

impl Stages {
    /// Sorts constructed stages into their slots; `names` are the plugins' names in
    /// [`StageKind::ALL`] order.
    pub fn assemble(stages: Vec<Stage>, plugin_names: [String; 6]) -> Result<Stages, EngineError> {
        let (mut tr, mut sm, mut cm, mut fu, mut ms, mut op) = (None, None, None, None, None, None);
        for s in stages {
            match s {
                Stage::Tracker(x) => tr = Some(x),
                Stage::ScanMatcher(x) => sm = Some(x),
                Stage::CellModel(x) => cm = Some(x),
                Stage::Fusion(x) => fu = Some(x),
                Stage::MapStore(x) => ms = Some(x),
                Stage::Optimizer(x) => op = Some(x),
            }
        }
        let missing = |k: StageKind| EngineError::new(format!("the pipeline has no {k} stage"));
        Ok(Stages {
            tracker: tr.ok_or_else(|| missing(StageKind::Tracker))?,
            scan_matcher: sm.ok_or_else(|| missing(StageKind::ScanMatcher))?,
            cell_model: cm.ok_or_else(|| missing(StageKind::CellModel))?,
            fusion: fu.ok_or_else(|| missing(StageKind::Fusion))?,
            map_store: ms.ok_or_else(|| missing(StageKind::MapStore))?,
            optimizer: op.ok_or_else(|| missing(StageKind::Optimizer))?,
            plugin_names,
            certify: false,
            fallback: None,
            retry_below: slam_core::stages::RETRY_BELOW_DEFAULT,
            retry_after_odometry_gap: slam_core::stages::RETRY_AFTER_ODOMETRY_GAP_DEFAULT,
            range_limit: slam_core::scan::MAX_RANGE_DEFAULT,
        })
    }

    /// Applies the host's own keys of the `[scan_matcher]` table
    /// (`slam_pipeline::host_keys`): `retry_below`, `retry_after_odometry_gap`, `range_limit`.
    pub fn apply_scan_matcher_keys(&mut self, host: &ParamValues) -> Result<(), String> {
        let limit = host.get::<f64>("range_limit", slam_core::scan::MAX_RANGE_DEFAULT)?;
        if !(limit.is_finite() && limit > 0.0) {
            return Err(format!(
                "[scan_matcher] range_limit = {limit}: must be a positive number of metres"
            ));
        }
        self.range_limit = limit;
        self.retry_below =
            host.get::<f64>("retry_below", slam_core::stages::RETRY_BELOW_DEFAULT)?;
        self.retry_after_odometry_gap = host.get::<f64>(
            "retry_after_odometry_gap",
            slam_core::stages::RETRY_AFTER_ODOMETRY_GAP_DEFAULT,
        )?;
        Ok(())
    }

    /// Checks that the stages fit together: the cell layout starts with occupancy and has
    /// every layer the scan matcher reads. Returns the layout.
    pub fn check_compatibility(&self) -> Result<CellLayout, EngineError> {
        let layout: CellLayout = guarded(&self.label(StageKind::CellModel), || {
            Ok(self.cell_model.layout())
        })?;
        if layout.names.first().map(String::as_str) != Some("occupancy")
            || layout.names.len() != layout.defaults.len()
        {
            return Err(EngineError::new(format!(
                "{}: a cell layout must start with the `occupancy` layer and give one default per layer",
                self.label(StageKind::CellModel)
            )));
        }
        let missing: Vec<String> = guarded(&self.label(StageKind::ScanMatcher), || {
            Ok(self.scan_matcher.required_layers())
        })?
        .into_iter()
        .filter(|l| !layout.has(l))
        .collect();
        if !missing.is_empty() {
            return Err(EngineError::new(format!(
                "{} needs cell layer(s) {} that {} does not provide (it has: {})",
                self.label(StageKind::ScanMatcher),
                missing.join(", "),
                self.label(StageKind::CellModel),
                layout.names.join(", ")
            )));
        }
        Ok(layout)
    }

    pub(crate) fn label(&self, kind: StageKind) -> String {
        let i = StageKind::ALL.iter().position(|k| *k == kind).unwrap_or(0);
        format!("{kind} plugin `{}`", self.plugin_names[i])
    }
}
