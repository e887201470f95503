//! The loop-closure table: the constraint search of a map store that closes loops.
//!
//! ```toml
//! [loop_closure]
//! sampling_ratio = 0.3             # the role's own keys (slam_core::loop_closure)
//! min_score = 0.55                 # the gate on step 0's score
//!
//! [[loop_closure.steps]]           # steps.0: the search
//! plugin = "branch_and_bound"
//! score_tolerance = 0.0
//!
//! [[loop_closure.steps]]           # steps.1: the refinement, from the search's pose
//! plugin = "least_squares"
//! max_iterations = 10
//! ```
//!
//! The steps are written, merged, overridden (`--set loop_closure.steps.1.max_iterations=5`)
//! and validated as a chain's ([`crate::chain_steps`]): each a scan matcher plugin, built in or
//! from a library, with that plugin's keys. A store that declares `closes_loops` and is given
//! no table gets [`DEFAULT_LOOP_CLOSURE`], Cartographer's constraint builder; a table beside
//! a store that does not is refused, since nothing would run it.

use std::path::Path;

use slam_core::capabilities::Capability;
use slam_core::loop_closure::LoopClosureParams;
use slam_core::params::{ParamSpec, ParamValue, ParamValues, Params};
use slam_core::{PluginInfo, StageKind};

use crate::chain::{StepsOf, resolve_steps, steps_of};
use crate::document::{LocatedError, Origin, StageTable, split_step_key};
use crate::resolve::{PluginCatalog, ResolvedStage};

/// The table's name in pipeline files and `--set`.
pub const LOOP_CLOSURE: &str = "loop_closure";

const STEPS_OF: StepsOf = StepsOf {
    table: LOOP_CLOSURE,
    what: "loop closure",
};

/// The loop closure of a store that closes loops when the pipeline writes none: Cartographer
/// 2D's constraint builder (`constraint_builder_2d.lua`): the fast correlative search (7 m,
/// 30°, depth 7, `min_score` 0.55, ties to the first pose as Cartographer's search has them),
/// then least squares with the constraint builder's weights 20 / 10 / 1 and 10 iterations.
pub const DEFAULT_LOOP_CLOSURE: &str = r#"[loop_closure]
[[loop_closure.steps]]
plugin = "branch_and_bound"
score_tolerance = 0.0
[[loop_closure.steps]]
plugin = "least_squares"
occupied_space_weight = 20.0
translation_weight = 10.0
rotation_weight = 1.0
max_iterations = 10
"#;

/// A validated loop closure: its own keys and its steps' keys, every default filled in.
#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedLoopClosure {
    /// `[loop_closure]`'s own keys ([`LoopClosureParams`]).
    pub params: ParamValues,
    /// Every step's keys under `steps.N.`, as a resolved chain holds them.
    pub steps: ParamValues,
    /// The specs of those keys (`slam plugins`, sweeps).
    pub step_specs: Vec<ParamSpec>,
    /// Whether a file or `--set` wrote the table; false for [`DEFAULT_LOOP_CLOSURE`].
    pub written: bool,
}

impl ResolvedLoopClosure {
    /// The steps as the scan matcher stages the host builds, in order.
    pub fn step_stages(&self, catalog: &dyn PluginCatalog) -> Result<Vec<ResolvedStage>, String> {
        steps_of(&self.steps, catalog, STEPS_OF)
    }

    /// The table as TOML: its own keys, then its steps as `[[loop_closure.steps]]`.
    pub fn to_toml(&self) -> toml::Table {
        let mut t = toml::Table::new();
        for (k, v) in &self.params.0 {
            t.insert(k.clone(), v.to_toml());
        }
        let mut steps: std::collections::BTreeMap<usize, toml::Table> = Default::default();
        for (k, v) in &self.steps.0 {
            if let Some((_, i, key)) = split_step_key(k) {
                steps
                    .entry(i)
                    .or_default()
                    .insert(key.to_owned(), v.to_toml());
            }
        }
        let steps = steps.into_values().map(toml::Value::Table).collect();
        t.insert(crate::STEPS.to_owned(), toml::Value::Array(steps));
        t
    }
}

/// The loop closure of a pipeline whose map store is `store`: the table as written, the
/// default for a store that closes loops, or none. Problems go to `errors`, located.
pub(crate) fn resolve_loop_closure(
    table: Option<&StageTable>,
    store: Option<&PluginInfo>,
    catalog: &dyn PluginCatalog,
    errors: &mut Vec<String>,
) -> Option<ResolvedLoopClosure> {
    let store = store?;
    let closes = store.capabilities.get(Capability::ClosesLoops) == Some(true);
    let default;
    let (table, written) = match (table, closes) {
        (Some(t), false) => {
            errors.push(at(
                &t.origin,
                format!(
                    "[{LOOP_CLOSURE}]: map store `{}` searches no loop closures (it does not declare {}), so nothing would run this table; remove it, or use a store that closes loops (submap_graph, particle_submap_graphs)",
                    store.name,
                    Capability::ClosesLoops
                ),
            ));
            return None;
        }
        (None, false) => return None,
        (Some(t), true) => (t, true),
        (None, true) => {
            default = default_table();
            (&default, false)
        }
    };
    let specs = LoopClosureParams::specs();
    let mut params = ParamValues::defaults(&specs);
    for (key, setting) in &table.params {
        if let Some((array, _, _)) = split_step_key(key) {
            if array != crate::STEPS {
                errors.push(at(
                    &setting.origin,
                    format!(
                        "unknown key `{key}` for [{LOOP_CLOSURE}]: its only array of tables is [[{LOOP_CLOSURE}.{}]]",
                        crate::STEPS
                    ),
                ));
            }
            continue;
        }
        let Some(spec) = specs.iter().find(|s| &s.name == key) else {
            let valid: Vec<&str> = specs.iter().map(|s| s.name.as_str()).collect();
            errors.push(at(
                &setting.origin,
                format!(
                    "unknown key `{key}` for [{LOOP_CLOSURE}]; valid keys: {}, [[{LOOP_CLOSURE}.{}]] (a step's keys go in its table)",
                    valid.join(", "),
                    crate::STEPS
                ),
            ));
            continue;
        };
        match ParamValue::from_toml(&setting.value, spec.kind)
            .and_then(|v| spec.check(&v).map(|_| v))
        {
            Ok(v) => {
                params.0.insert(key.clone(), v);
            }
            Err(e) => errors.push(at(&setting.origin, format!("[{LOOP_CLOSURE}] {key}: {e}"))),
        }
    }
    let (step_specs, steps) = resolve_steps(table, catalog, errors, STEPS_OF);
    Some(ResolvedLoopClosure {
        params,
        steps,
        step_specs,
        written,
    })
}

fn default_table() -> StageTable {
    crate::document::parse_loop_closure(Path::new("(default [loop_closure])"), DEFAULT_LOOP_CLOSURE)
        .expect("the default loop closure parses")
}

fn at(origin: &Origin, message: String) -> String {
    LocatedError {
        origin: origin.clone(),
        message,
    }
    .to_string()
}

/// The store of a set of stages, for callers that hold only resolved stages.
pub(crate) fn store_info(stages: &[ResolvedStage]) -> Option<&PluginInfo> {
    stages
        .iter()
        .find(|s| s.kind == StageKind::MapStore)
        .map(|s| &s.info)
}
