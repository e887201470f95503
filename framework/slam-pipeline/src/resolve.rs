//! Checking a document against the plugins' parameter specs.

use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;

use slam_core::params::{ParamSpec, ParamValue, ParamValues};
use slam_core::{PluginInfo, StageKind};

use slam_core::capabilities::Severity;

use crate::document::{LocatedError, Origin, PipelineDoc, ReadError, Setting};

/// What validation needs to know about plugins.
pub trait PluginCatalog {
    fn find(&self, kind: StageKind, name: &str) -> Option<PluginInfo>;
    /// Names of the available plugins of a kind, for error messages.
    fn names(&self, kind: StageKind) -> Vec<String>;
}

/// One stage, fully specified: every parameter has a value.
#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedStage {
    pub kind: StageKind,
    pub plugin: String,
    pub library: Option<String>,
    pub info: PluginInfo,
    pub params: ParamValues,
    /// Keys the host reads itself, whatever the plugin ([`host_keys`]); empty for stages
    /// without any.
    pub host: ParamValues,
}

/// Keys of a stage table that the host reads rather than the plugin, with their defaults. The
/// `[optimizer]` table has `certify` (record the optimality certificate of every optimisation in
/// `run.json`) and `fallback` (an optimizer plugin run when a result is not certified; "" for
/// none); the `[scan_matcher]` table has `retry_below` (a match scoring below that fraction of
/// the run's recent median best score is retried from other motion guesses),
/// `retry_after_odometry_gap` (an interval interpolated across a longer odometry gap is) and
/// `range_limit` (the run's range cap, applied to every scan before any stage). A plugin
/// parameter of the same name is shadowed by them.
pub fn host_keys(kind: StageKind) -> Vec<ParamSpec> {
    match kind {
        StageKind::ScanMatcher => vec![
            ParamSpec::new(
                "retry_below",
                slam_core::stages::RETRY_BELOW_DEFAULT,
                "Retry a match that scores below this fraction of the median of the run's recent best scores from the other motion guesses (constant velocity, raw odometry, no motion) and keep the best; 0 (default) turns it off: choosing by score alone broke Cartographer on ACES with stalled odometry (docs/faults.md)",
            )
            .range(0.0, 1.0),
            ParamSpec::new(
                "retry_after_odometry_gap",
                slam_core::stages::RETRY_AFTER_ODOMETRY_GAP_DEFAULT,
                "Seconds without odometry beyond which a processed interval interpolated across the gap (through which the odometry moved more than 0.1 m or 0.1 rad) is doubted and its matches are also tried from the other motion guesses (constant velocity, raw odometry, no motion), keeping the best; 0 (default) turns it off: 1 s kept GMapping whole under odometry dropouts at ACES's fastest turns but broke Cartographer where a stall met ACES's own gap (docs/faults.md)",
            )
            .range(0.0, 1e6),
            ParamSpec::new(
                "range_limit",
                slam_core::scan::MAX_RANGE_DEFAULT,
                "Range cap of the run, metres, applied to every scan before any stage sees it: the scan's range_max becomes the smaller of the two, and a reading at or beyond the cap is a no-return (counted in beams_no_return). Default 80: the SICK LMS of the benchmark logs; it bounds what a reading of 1e30 m or a wrong range_max costs (docs/reliability.md)",
            )
            .range(0.1, 1000.0),
        ],
        StageKind::Optimizer => vec![
            ParamSpec::new(
                "certify",
                false,
                "Certify every optimisation's result (Lagrangian-dual certificate of the graph's cost with chordal heading residual) and record it in run.json",
            ),
            ParamSpec::new(
                "fallback",
                String::new(),
                "Optimizer plugin (default parameters) run when a result is not certified; its result replaces the local one when it is certified or lower; \"\" for none. Implies certify",
            ),
        ],
        _ => Vec::new(),
    }
}

/// A pipeline ready to build.
#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedPipeline {
    pub name: String,
    pub description: Option<String>,
    pub files: Vec<PathBuf>,
    /// In [`StageKind::ALL`] order.
    pub stages: Vec<ResolvedStage>,
    /// One line each: combinations of plugins that run but degenerate
    /// ([`slam_core::capabilities`]), and parameters a plugin switch dropped that the new
    /// plugin also takes. `slam check` and `slam run` print them.
    pub warnings: Vec<String>,
    /// One line each: parameters a plugin switch dropped that the new plugin does not take
    /// (they could not apply; `--verbose` shows them).
    pub notes: Vec<String>,
    /// The map store's loop closure (`[loop_closure]`, or the default of a store that closes
    /// loops); None for a store that closes none.
    pub loop_closure: Option<crate::loop_closure::ResolvedLoopClosure>,
}

impl ResolvedPipeline {
    pub fn stage(&self, kind: StageKind) -> &ResolvedStage {
        self.stages
            .iter()
            .find(|s| s.kind == kind)
            .expect("a resolved pipeline has every stage")
    }

    /// The pipeline as a self-contained TOML file with every default written out.
    pub fn to_toml_string(&self) -> String {
        let mut root = toml::Table::new();
        root.insert("name".into(), toml::Value::String(self.name.clone()));
        if let Some(d) = &self.description {
            root.insert("description".into(), toml::Value::String(d.clone()));
        }
        for s in &self.stages {
            let mut t = toml::Table::new();
            t.insert("plugin".into(), toml::Value::String(s.plugin.clone()));
            if let Some(l) = &s.library {
                t.insert("library".into(), toml::Value::String(l.clone()));
            }
            // A chain's `steps.N.KEY` as its [[scan_matcher.steps]] tables, in step order.
            let mut arrays: BTreeMap<&str, BTreeMap<usize, toml::Table>> = BTreeMap::new();
            for (k, v) in s.params.0.iter().chain(&s.host.0) {
                match crate::document::split_step_key(k) {
                    Some((array, i, key)) => {
                        arrays
                            .entry(array)
                            .or_default()
                            .entry(i)
                            .or_default()
                            .insert(key.to_owned(), v.to_toml());
                    }
                    None => {
                        t.insert(k.clone(), v.to_toml());
                    }
                }
            }
            for (array, steps) in arrays {
                let steps = steps.into_values().map(toml::Value::Table).collect();
                t.insert(array.to_owned(), toml::Value::Array(steps));
            }
            root.insert(s.kind.table().into(), toml::Value::Table(t));
        }
        if let Some(lc) = &self.loop_closure {
            root.insert(
                crate::loop_closure::LOOP_CLOSURE.into(),
                toml::Value::Table(lc.to_toml()),
            );
        }
        toml::to_string(&root).expect("scalars and tables serialise")
    }
}

/// Every problem found, one per line.
#[derive(Clone, Debug, PartialEq)]
pub struct PipelineError(pub Vec<String>);

impl fmt::Display for PipelineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0.join("\n"))
    }
}

impl std::error::Error for PipelineError {}

impl From<ReadError> for PipelineError {
    fn from(e: ReadError) -> Self {
        PipelineError(vec![e.to_string()])
    }
}

fn at(origin: &Origin, message: String) -> String {
    LocatedError {
        origin: origin.clone(),
        message,
    }
    .to_string()
}

/// Validates a document: all six stages present, plugins known, every key known, every value
/// of the right type and in range. Collects all problems rather than stopping at the first.
pub fn resolve(
    doc: &PipelineDoc,
    catalog: &dyn PluginCatalog,
) -> Result<ResolvedPipeline, PipelineError> {
    let file = doc.files.first().cloned().unwrap_or_default();
    let mut errors = Vec::new();
    let mut stages = Vec::new();
    let missing: Vec<&str> = StageKind::ALL
        .iter()
        .filter(|k| !doc.stages.contains_key(k))
        .map(|k| k.table())
        .collect();
    if !missing.is_empty() {
        let tables: Vec<String> = missing.iter().map(|t| format!("[{t}]")).collect();
        errors.push(format!("{}: missing stage table(s) {} (every pipeline names a plugin for each of the six stages)", file.display(), tables.join(", ")));
    }
    for (kind, table) in &doc.stages {
        let Some(plugin) = &table.plugin else {
            errors.push(at(
                &table.origin,
                format!("[{}] has no `plugin` key", kind.table()),
            ));
            continue;
        };
        let name = plugin.value.as_str().unwrap_or_default();
        let Some(info) = catalog.find(*kind, name) else {
            let mut names = catalog.names(*kind);
            names.sort();
            errors.push(at(
                &plugin.origin,
                format!(
                    "unknown {kind} plugin `{name}`; available: {}",
                    if names.is_empty() {
                        "none".into()
                    } else {
                        names.join(", ")
                    }
                ),
            ));
            continue;
        };
        let chain = crate::chain::is_chain(*kind, name);
        let mut info = info;
        let mut values = if chain {
            ParamValues::default()
        } else {
            ParamValues::defaults(&info.params)
        };
        let host_specs = host_keys(*kind);
        let mut host = ParamValues::defaults(&host_specs);
        for (key, setting) in &table.params {
            if let Some((array, _, _)) = crate::document::split_step_key(key) {
                if !(chain && array == crate::chain::STEPS) {
                    errors.push(at(
                        &setting.origin,
                        format!(
                            "unknown key `{key}` for {kind} plugin `{name}`: only `[scan_matcher] plugin = \"{}\"` takes an array of tables ([[scan_matcher.{}]])",
                            crate::chain::CHAIN,
                            crate::chain::STEPS
                        ),
                    ));
                }
                continue;
            }
            if let Some(spec) = host_specs.iter().find(|s| &s.name == key) {
                let checked = ParamValue::from_toml(&setting.value, spec.kind)
                    .and_then(|v| spec.check(&v).map(|_| v));
                match checked {
                    Ok(v) => {
                        if let (StageKind::Optimizer, "fallback", ParamValue::Str(f)) =
                            (*kind, key.as_str(), &v)
                            && !f.is_empty()
                            && catalog.find(StageKind::Optimizer, f).is_none()
                        {
                            let mut names = catalog.names(StageKind::Optimizer);
                            names.sort();
                            errors.push(at(
                                &setting.origin,
                                format!(
                                    "[optimizer] fallback: unknown optimizer plugin `{f}`; available: {}",
                                    names.join(", ")
                                ),
                            ));
                            continue;
                        }
                        host.0.insert(key.clone(), v);
                    }
                    Err(e) => errors.push(at(
                        &setting.origin,
                        format!("[{}] {key}: {e}", kind.table()),
                    )),
                }
                continue;
            }
            if chain {
                let mut valid: Vec<&str> = host_specs.iter().map(|s| s.name.as_str()).collect();
                valid.push("[[scan_matcher.steps]]");
                let why = if key == crate::chain::STEPS || key.starts_with("steps.") {
                    format!(
                        "[scan_matcher] {key}: expected the chain's steps as an array of tables ([[scan_matcher.steps]], or steps.N.KEY with N = 0, 1, … in --set), found {}",
                        setting.value.type_str()
                    )
                } else {
                    format!(
                        "unknown key `{key}` for scan matcher plugin `chain` (a step's keys go in its [[scan_matcher.steps]] table); valid keys: plugin, {}",
                        valid.join(", ")
                    )
                };
                errors.push(at(&setting.origin, why));
                continue;
            }
            let Some(spec) = info.params.iter().find(|s| &s.name == key) else {
                let valid: Vec<&str> = host_specs
                    .iter()
                    .chain(&info.params)
                    .map(|s| s.name.as_str())
                    .collect();
                errors.push(at(
                    &setting.origin,
                    format!(
                        "unknown key `{key}` for {kind} plugin `{name}`; valid keys: plugin, library{}{}",
                        if valid.is_empty() { "" } else { ", " },
                        valid.join(", ")
                    ),
                ));
                continue;
            };
            let checked = ParamValue::from_toml(&setting.value, spec.kind)
                .and_then(|v| spec.check(&v).map(|_| v));
            match checked {
                Ok(v) => {
                    values.0.insert(key.clone(), v);
                }
                Err(e) => errors.push(at(
                    &setting.origin,
                    format!("[{}] {key}: {e}", kind.table()),
                )),
            }
        }
        if chain {
            let (specs, steps) =
                crate::chain::resolve_steps(table, catalog, &mut errors, crate::chain::CHAIN_STEPS);
            info.params = specs;
            values = steps;
        }
        stages.push(ResolvedStage {
            kind: *kind,
            plugin: name.to_owned(),
            library: table
                .library
                .as_ref()
                .and_then(|l| l.value.as_str().map(str::to_owned)),
            info,
            params: values,
            host,
        });
    }
    if !errors.is_empty() {
        return Err(PipelineError(errors));
    }
    stages.sort_by_key(|s| s.kind);
    let loop_closure = crate::loop_closure::resolve_loop_closure(
        doc.loop_closure.as_ref(),
        crate::loop_closure::store_info(&stages),
        catalog,
        &mut errors,
    );
    if !errors.is_empty() {
        return Err(PipelineError(errors));
    }
    let (mut warnings, notes) = dropped_params(doc, &stages);
    let infos: Vec<PluginInfo> = stages
        .iter()
        .map(|s| {
            let mut info = s.info.clone();
            if crate::chain::is_chain(s.kind, &s.plugin) {
                info.capabilities = chain_capabilities(s, catalog);
            }
            info
        })
        .collect();
    for f in slam_core::capabilities::check(&infos) {
        let line = format!("{}: {}", file.display(), f.message);
        match f.severity {
            Severity::Refuse => errors.push(line),
            Severity::Warn => warnings.push(line),
        }
    }
    if !errors.is_empty() {
        return Err(PipelineError(errors));
    }
    Ok(ResolvedPipeline {
        name: doc.name.clone().unwrap_or_else(|| {
            file.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        }),
        description: doc.description.clone(),
        files: doc.files.clone(),
        stages,
        warnings,
        notes,
        loop_closure,
    })
}

/// Warnings and notes about what plugin switches dropped ([`PipelineDoc::dropped`]): a
/// parameter the table's final plugin also takes, and that nothing set again, silently took
/// that plugin's default (a warning); one it does not take could not have applied (a note).
fn dropped_params(doc: &PipelineDoc, stages: &[ResolvedStage]) -> (Vec<String>, Vec<String>) {
    let (mut warnings, mut notes) = (Vec::new(), Vec::new());
    for d in &doc.dropped {
        let (Some(table), Some(stage)) = (
            doc.stages.get(&d.kind),
            stages.iter().find(|s| s.kind == d.kind),
        ) else {
            continue;
        };
        let lost: Vec<(&String, &Setting)> = d
            .params
            .iter()
            .filter(|(k, _)| !table.params.contains_key(*k))
            .collect();
        let (taken, foreign): (Vec<_>, Vec<_>) = lost
            .into_iter()
            .partition(|(k, _)| stage.info.params.iter().any(|s| &s.name == *k));
        let head = format!(
            "{}: [{}] switches plugin `{}` to `{}`",
            d.origin,
            d.kind.table(),
            d.from,
            d.to
        );
        if !taken.is_empty() {
            let keys: Vec<String> = taken
                .iter()
                .map(|(k, s)| {
                    let default = stage
                        .params
                        .0
                        .get(*k)
                        .map(|v| v.to_toml().to_string())
                        .unwrap_or_default();
                    format!(
                        "{k} = {} (set at {}; `{}` now has its default {default})",
                        s.value, s.origin, stage.plugin
                    )
                })
                .collect();
            warnings.push(format!(
                "{head} and drops what was set for `{}` that `{}` also takes: {}; set {} again in [{}] to keep {}",
                d.from,
                stage.plugin,
                keys.join(", "),
                if taken.len() == 1 { "it" } else { "them" },
                d.kind.table(),
                if taken.len() == 1 { "it" } else { "them" },
            ));
        }
        if !foreign.is_empty() {
            let keys: Vec<&str> = foreign.iter().map(|(k, _)| k.as_str()).collect();
            notes.push(format!(
                "{head} and drops what was set for `{}` that `{}` does not take: {}",
                d.from,
                stage.plugin,
                keys.join(", ")
            ));
        }
    }
    (warnings, notes)
}

/// What a chain of scan matchers declares: it reports a likelihood when one of its steps does
/// (its log-likelihood is the last reporting step's), it does not when every step declares it
/// does not, and it is undeclared otherwise (so the rules that read it stay silent).
fn chain_capabilities(
    chain: &ResolvedStage,
    catalog: &dyn PluginCatalog,
) -> slam_core::capabilities::Capabilities {
    use slam_core::capabilities::{Capabilities, Capability};
    let mut out = Capabilities::default();
    let Ok(steps) = crate::chain::chain_steps(chain, catalog) else {
        return out;
    };
    let declared: Vec<Option<bool>> = steps
        .iter()
        .map(|s| s.info.capabilities.get(Capability::ReportsLikelihood))
        .collect();
    if declared.contains(&Some(true)) {
        out.set(Capability::ReportsLikelihood, true);
    } else if declared.iter().all(|d| *d == Some(false)) {
        out.set(Capability::ReportsLikelihood, false);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use slam_core::params::ParamSpec;

    struct Catalog;
    impl PluginCatalog for Catalog {
        fn find(&self, kind: StageKind, name: &str) -> Option<PluginInfo> {
            (name == "p").then(|| PluginInfo {
                kind,
                name: "p".into(),
                version: "1".into(),
                summary: String::new(),
                params: vec![
                    ParamSpec::new("sigma", 0.1f64, "").range(0.0, 1.0),
                    ParamSpec::new("steps", 3u32, "").range(1.0, 10.0),
                ],
                capabilities: Default::default(),
            })
        }
        fn names(&self, _: StageKind) -> Vec<String> {
            vec!["p".into()]
        }
    }

    fn doc(text: &str) -> (tempfile::TempDir, PipelineDoc) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("pipe.toml");
        std::fs::write(&p, text).unwrap();
        let d = PipelineDoc::load(&p).unwrap();
        (dir, d)
    }

    const ALL_P: &str = "[tracker]\nplugin = \"p\"\n[scan_matcher]\nplugin = \"p\"\n[cell_model]\nplugin = \"p\"\n[fusion]\nplugin = \"p\"\n[map_store]\nplugin = \"p\"\n[optimizer]\nplugin = \"p\"\n";

    #[test]
    fn valid_pipeline_resolves_with_defaults_and_round_trips() {
        let (_d, doc) =
            doc(&format!("{ALL_P}[scan_matcher.x]\n").replace("[scan_matcher.x]\n", ""));
        let r = resolve(&doc, &Catalog).unwrap();
        assert_eq!(r.stages.len(), 6);
        assert_eq!(
            r.stage(StageKind::ScanMatcher).params.0["steps"],
            ParamValue::Int(3)
        );
        let text = r.to_toml_string();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("pipe.toml");
        std::fs::write(&p, &text).unwrap();
        let again = resolve(&PipelineDoc::load(&p).unwrap(), &Catalog).unwrap();
        assert_eq!(again.stages, r.stages);
    }

    #[test]
    fn unknown_key_wrong_type_and_range_are_located() {
        let text = ALL_P.replace(
            "[scan_matcher]\nplugin = \"p\"\n",
            "[scan_matcher]\nplugin = \"p\"\nsigmaa = 0.2\nsteps = \"many\"\nsigma = 4.0\n",
        );
        let (_d, doc) = doc(&text);
        let e = resolve(&doc, &Catalog).unwrap_err();
        assert_eq!(e.0.len(), 3, "{e}");
        let all = e.to_string();
        assert!(
            all.contains("pipe.toml:5:1: unknown key `sigmaa`")
                && all.contains("valid keys: plugin, library, retry_below, retry_after_odometry_gap, range_limit, sigma, steps"),
            "{all}"
        );
        assert!(
            all.contains("pipe.toml:6:1: [scan_matcher] steps: expected integer, found string"),
            "{all}"
        );
        assert!(
            all.contains("pipe.toml:7:1: [scan_matcher] sigma: 4.0 is out of range [0, 1]"),
            "{all}"
        );
    }

    #[test]
    fn unknown_plugin_and_missing_tables_are_reported() {
        let (_d, doc) = doc("[tracker]\nplugin = \"q\"\n");
        let e = resolve(&doc, &Catalog).unwrap_err().to_string();
        assert!(e.contains("missing stage table(s) [scan_matcher], [cell_model], [fusion], [map_store], [optimizer]"), "{e}");
        assert!(
            e.contains("pipe.toml:2:10: unknown tracker plugin `q`; available: p"),
            "{e}"
        );
    }

    #[test]
    fn optimizer_host_keys_resolve_apart_from_the_plugin_and_round_trip() {
        let text = ALL_P.replace(
            "[optimizer]\nplugin = \"p\"\n",
            "[optimizer]\nplugin = \"p\"\ncertify = true\nfallback = \"p\"\nsigma = 0.5\n",
        );
        let (_d, d) = doc(&text);
        let r = resolve(&d, &Catalog).unwrap();
        let opt = r.stage(StageKind::Optimizer);
        assert_eq!(opt.host.0["certify"], ParamValue::Bool(true));
        assert_eq!(opt.host.0["fallback"], ParamValue::Str("p".into()));
        assert!(!opt.params.0.contains_key("certify"));
        assert_eq!(opt.params.0["sigma"], ParamValue::Float(0.5));
        // Other stages have no host keys; the written file reproduces the host keys.
        assert!(r.stage(StageKind::Tracker).host.0.is_empty());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("again.toml");
        std::fs::write(&p, r.to_toml_string()).unwrap();
        let again = resolve(&PipelineDoc::load(&p).unwrap(), &Catalog).unwrap();
        assert_eq!(again.stages, r.stages);
        // Unknown fallback plugins and host keys on other stages are located errors.
        let (_d, d) = doc(&text.replace("fallback = \"p\"", "fallback = \"q\""));
        let e = resolve(&d, &Catalog).unwrap_err().to_string();
        assert!(
            e.contains(
                "pipe.toml:14:1: [optimizer] fallback: unknown optimizer plugin `q`; available: p"
            ),
            "{e}"
        );
        let (_d, d) = doc(&ALL_P.replace(
            "[tracker]\nplugin = \"p\"\n",
            "[tracker]\nplugin = \"p\"\ncertify = true\n",
        ));
        let e = resolve(&d, &Catalog).unwrap_err().to_string();
        assert!(
            e.contains("unknown key `certify` for tracker plugin `p`"),
            "{e}"
        );
    }

    #[test]
    fn command_line_override_errors_name_the_override() {
        let (_d, mut doc) = doc(ALL_P);
        doc.apply_override("scan_matcher.sigma=-1").unwrap();
        let e = resolve(&doc, &Catalog).unwrap_err().to_string();
        assert!(
            e.starts_with(
                "--set scan_matcher.sigma=-1: [scan_matcher] sigma: -1.0 is out of range"
            ),
            "{e}"
        );
    }
}
