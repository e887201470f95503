/*!
Stage-level conformance checks for plugins of every stage kind.

A plugin author runs these against a plugin to learn whether it keeps the contracts of its
stage kind: it builds from its defaults, gives the same answer for the same input, turns bad
input into errors rather than panics, and does its job — a tracker's predictions scatter around
odometry, a scan matcher corrects a perturbed guess, a cell model marks beams free and their
end points occupied within the tiles it declared, fusion falls back to the prediction without a
match, a map store keeps one trajectory pose per processed scan and maps a simulated drive, an
optimizer lowers a graph's cost and recovers a loop. Every check is a measurement on simulated
data with ground truth and fails with a sentence saying what was measured.

This crate depends on `slam-core`, `slam-abi` and the simulator (without the log readers), and
on no plugin (the reference cell models some checks need come from the caller,
[`Factories::with_companions`]), so a plugin crate's own `cargo test` builds it in
seconds. The checks that run a whole pipeline (the engine, the host's registry) are in
`slam-conformance`, which runs these too; `slam conformance LIBRARY` prints both.

```no_run
use slam_conformance_core::{Factories, check_plugin};
# fn my_plugins() -> Vec<Box<dyn slam_core::PluginFactory>> { Vec::new() }
# fn reference_cells() -> Vec<Box<dyn slam_core::PluginFactory>> { Vec::new() }
// reference_cells(): cells_tinyslam::plugins() and the others of REFERENCE_CELLS.
let plugins = Factories::new(my_plugins()).with_companions(reference_cells());
let report = check_plugin(&plugins, slam_core::StageKind::CellModel, "my_cells");
assert!(report.passed(), "{report}");
```
*/

mod cells;
mod fusion;
mod mapstore;
mod matcher;
mod optimizer;
mod report;
mod tracker;
pub mod world;

pub use cells::REFERENCE_CELLS;
pub use optimizer::{LoopGraph, loop_graph, rms_error};
pub use report::{Check, ConformanceReport, Outcome, no_panic};

use std::panic::{AssertUnwindSafe, catch_unwind};

use slam_core::params::ParamValues;
use slam_core::rng::derive_seed_str;
use slam_core::stages::CellModel;
use slam_core::{PluginFactory, Stage, StageKind};

/// Where the checks get plugins from: the plugin under test and the companions some checks
/// need (a cell model to build a scan matcher's map or to drive a map store).
pub trait Plugins {
    /// Builds plugin `name` of stage `kind` with its default parameters, for run seed `seed`
    /// (the stage's own seed derived from it as the host derives it for a run).
    fn create(&self, kind: StageKind, name: &str, seed: u64) -> Result<Stage, String>;
    /// The names of the available plugins of a kind.
    fn names(&self, kind: StageKind) -> Vec<String>;
    /// Where plugin `name` comes from, for the report ("built-in", a library's path, …).
    fn origin(&self, _kind: StageKind, _name: &str) -> String {
        "linked".to_owned()
    }
}

/// Plugins from factories: a plugin crate's own, then the companions some checks need (the
/// reference cell models of [`REFERENCE_CELLS`], which a plugin crate's tests take from the
/// framework's cell-model plugins as dev-dependencies: this crate depends on no plugin).
pub struct Factories {
    factories: Vec<Box<dyn PluginFactory>>,
    wrap: fn(Stage) -> Stage,
    origin: &'static str,
}

impl Factories {
    pub fn new(plugins: Vec<Box<dyn PluginFactory>>) -> Factories {
        Factories {
            factories: plugins,
            wrap: |s| s,
            origin: "linked",
        }
    }

    /// Adds plugins the checks use besides the one under test, e.g. the reference cell models
    /// (`cells_tinyslam::plugins()`, `cells_odds::plugins()`, `cells_hit_mean::plugins()`); a
    /// factory of the same kind and name already present wins.
    pub fn with_companions(mut self, companions: Vec<Box<dyn PluginFactory>>) -> Factories {
        for f in companions {
            let i = f.info();
            if !self.factories.iter().any(|g| {
                let j = g.info();
                j.kind == i.kind && j.name == i.name
            }) {
                self.factories.push(f);
            }
        }
        self
    }

    /// Every stage built is sent through the ABI adapters and back, in process
    /// (`slam_abi::import::round_trip`): what the host does with a loaded library, less the
    /// loading.
    pub fn through_abi(mut self) -> Factories {
        self.wrap = slam_abi::import::round_trip;
        self.origin = "linked, through the ABI adapters";
        self
    }
}

impl Plugins for Factories {
    fn create(&self, kind: StageKind, name: &str, seed: u64) -> Result<Stage, String> {
        let f = self
            .factories
            .iter()
            .find(|f| {
                let i = f.info();
                i.kind == kind && i.name == name
            })
            .ok_or_else(|| format!("no {kind} plugin `{name}` is registered"))?;
        let values = ParamValues::defaults(&f.info().params);
        let label = format!("{kind} plugin `{name}`");
        match catch_unwind(AssertUnwindSafe(|| {
            f.create(&values, derive_seed_str(seed, kind.table()))
        })) {
            Ok(Ok(s)) => Ok((self.wrap)(s)),
            Ok(Err(e)) => Err(format!("{label}: {e}")),
            Err(p) => Err(format!(
                "{label} panicked while being built: {}",
                slam_core::error::panic_message(&*p)
            )),
        }
    }

    fn names(&self, kind: StageKind) -> Vec<String> {
        self.factories
            .iter()
            .map(|f| f.info())
            .filter(|i| i.kind == kind)
            .map(|i| i.name)
            .collect()
    }

    fn origin(&self, _kind: StageKind, _name: &str) -> String {
        self.origin.to_owned()
    }
}

/// Builds plugin `name` of `kind` and checks the stage it builds is of that kind.
pub(crate) fn build(
    plugins: &dyn Plugins,
    kind: StageKind,
    name: &str,
    seed: u64,
) -> Result<Stage, String> {
    let s = plugins.create(kind, name, seed)?;
    if s.kind() != kind {
        return Err(format!("declared as a {kind} but built a {}", s.kind()));
    }
    Ok(s)
}

/// The first cell model that provides every layer in `layers`, built with its defaults:
/// [`REFERENCE_CELLS`] in order, then any other available.
pub fn cells_for(plugins: &dyn Plugins, layers: &[String]) -> Option<(String, Box<dyn CellModel>)> {
    let mut names: Vec<String> = REFERENCE_CELLS.iter().map(|s| s.to_string()).collect();
    names.extend(plugins.names(StageKind::CellModel));
    names.into_iter().find_map(|n| {
        let Ok(Stage::CellModel(c)) = plugins.create(StageKind::CellModel, &n, 1) else {
            return None;
        };
        let layout = no_panic(|| c.layout()).ok()?;
        layers.iter().all(|l| layout.has(l)).then_some((n, c))
    })
}

const BUILDS: &str = "builds from its defaults";

/// The stage-level checks of plugin `name` of stage `kind`: that it builds, then the checks
/// of its kind.
pub fn check_stage(plugins: &dyn Plugins, kind: StageKind, name: &str) -> Vec<Check> {
    let mut out = vec![match build(plugins, kind, name, 1) {
        Ok(_) => Check::pass(BUILDS, "built with seed 1"),
        Err(e) => Check::fail(BUILDS, e),
    }];
    if out[0].outcome != Outcome::Passed {
        return out;
    }
    out.extend(match kind {
        StageKind::Tracker => tracker::checks(plugins, name),
        StageKind::ScanMatcher => matcher::checks(plugins, name),
        StageKind::CellModel => cells::checks(plugins, name),
        StageKind::Fusion => fusion::checks(plugins, name),
        StageKind::MapStore => mapstore::checks(plugins, name),
        StageKind::Optimizer => optimizer::checks(plugins, name),
    });
    out
}

/// [`check_stage`] as a report.
pub fn check_plugin(plugins: &dyn Plugins, kind: StageKind, name: &str) -> ConformanceReport {
    let mut r = ConformanceReport::new(kind, name, plugins.origin(kind, name));
    r.checks = check_stage(plugins, kind, name);
    r
}
