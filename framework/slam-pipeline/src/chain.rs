//! The chained scan matcher: `[scan_matcher] plugin = "chain"` with its steps.
//!
//! ```toml
//! [scan_matcher]
//! plugin = "chain"
//!
//! [[scan_matcher.steps]]          # step 0: a coarse search over a wide window
//! plugin = "branch_and_bound"
//! linear_search_window = 0.5
//!
//! [[scan_matcher.steps]]          # step 1: refined from step 0's pose
//! plugin = "least_squares"
//! max_iterations = 20
//! ```
//!
//! Each step is a scan matcher plugin, built in or from a library (`library = "…"` in its
//! table, relative to the file), with that plugin's keys. The document names a step's keys
//! `steps.N.KEY` (N from 0, in file order), as `--set scan_matcher.steps.1.max_iterations=5`
//! and sweep parameters address them; a resolved chain declares every step's keys under those
//! names, so `slam check` validates them against the step plugin's parameter specs and a
//! sweep knows which apply. The host builds each step as an ordinary stage and runs them in
//! order (slam-host's `chain`).

use slam_core::params::{ParamSpec, ParamValue, ParamValues};
use slam_core::{PluginInfo, StageKind};

use crate::document::{LocatedError, Origin, StageTable, split_step_key};
use crate::resolve::{PluginCatalog, ResolvedStage, host_keys};

/// The name of the chained scan matcher.
pub const CHAIN: &str = "chain";

/// The key of a chain's array of steps (`[[scan_matcher.steps]]`).
pub const STEPS: &str = "steps";

/// Steps a chain may have: far more than any search needs, and a bound on what a key such as
/// `steps.4000000000.plugin` could make the reader allocate.
pub const MAX_STEPS: usize = 64;

/// Whether a stage's plugin is the chain the host composes from its steps.
pub fn is_chain(kind: StageKind, plugin: &str) -> bool {
    kind == StageKind::ScanMatcher && plugin == CHAIN
}

fn at(origin: &Origin, message: String) -> String {
    LocatedError {
        origin: origin.clone(),
        message,
    }
    .to_string()
}

/// One step as written: its plugin and library settings and its other keys.
struct WrittenStep<'a> {
    /// Where the step's first key was written (for errors about the step as a whole).
    origin: &'a Origin,
    plugin: Option<(&'a toml::Value, &'a Origin)>,
    library: Option<(&'a toml::Value, &'a Origin)>,
    keys: Vec<(&'a str, &'a crate::document::Setting)>,
}

/// Validates a chain's steps against their plugins' specs: every key of `table` named
/// `steps.N.KEY`. Returns the specs and values of the resolved chain, every step's keys under
/// `steps.N.`: `steps.N.plugin`, `steps.N.library` (if set), then each parameter of the step's
/// plugin with its default filled in. Problems go to `errors`, located.
/// Whose steps these are, for messages: the table and what it is ("chain", "loop closure").
#[derive(Clone, Copy, Debug)]
pub(crate) struct StepsOf {
    pub table: &'static str,
    pub what: &'static str,
}

/// A chain's steps.
pub(crate) const CHAIN_STEPS: StepsOf = StepsOf {
    table: "scan_matcher",
    what: "chain",
};

pub(crate) fn resolve_steps(
    table: &StageTable,
    catalog: &dyn PluginCatalog,
    errors: &mut Vec<String>,
    of: StepsOf,
) -> (Vec<ParamSpec>, ParamValues) {
    let StepsOf { table: t, what } = of;
    let mut steps: Vec<Option<WrittenStep<'_>>> = Vec::new();
    for (key, setting) in &table.params {
        let Some((STEPS, index, rest)) = split_step_key(key) else {
            continue;
        };
        if index >= MAX_STEPS {
            errors.push(at(
                &setting.origin,
                format!("[{t}] {key}: a {what} has at most {MAX_STEPS} steps"),
            ));
            continue;
        }
        if steps.len() <= index {
            steps.resize_with(index + 1, || None);
        }
        let step = steps[index].get_or_insert_with(|| WrittenStep {
            origin: &setting.origin,
            plugin: None,
            library: None,
            keys: Vec::new(),
        });
        match rest {
            "plugin" => step.plugin = Some((&setting.value, &setting.origin)),
            "library" => step.library = Some((&setting.value, &setting.origin)),
            k => step.keys.push((k, setting)),
        }
    }
    let mut specs = Vec::new();
    let mut values = ParamValues::default();
    if steps.is_empty() {
        errors.push(at(
            &table.origin,
            format!(
                "{}: one [[{t}.{STEPS}]] table per matcher, in order, each with `plugin = \"…\"` and that plugin's keys",
                if t == StageKind::ScanMatcher.table() {
                    format!("[{t}] plugin `{CHAIN}` needs its steps")
                } else {
                    format!("[{t}] needs its steps")
                }
            ),
        ));
        return (specs, values);
    }
    let mut names = catalog.names(StageKind::ScanMatcher);
    names.retain(|n| n != CHAIN);
    names.sort();
    for (i, step) in steps.iter().enumerate() {
        let Some(step) = step else {
            // Only `--set` can leave a gap: the first key of a later step says where.
            let later = steps[i..].iter().flatten().next().map(|s| s.origin);
            errors.push(at(
                later.unwrap_or(&table.origin),
                format!(
                    "[{t}] {STEPS}.{i}: the {what}'s steps are numbered 0, 1, … without gaps, and it has no step {i}"
                ),
            ));
            continue;
        };
        let prefix = format!("{STEPS}.{i}");
        let Some((plugin, plugin_at)) = step.plugin else {
            errors.push(at(
                step.origin,
                format!("[{t}] {prefix} has no `plugin` key"),
            ));
            continue;
        };
        let Some(name) = plugin.as_str() else {
            errors.push(at(
                plugin_at,
                format!(
                    "[{t}] {prefix}.plugin: expected string, found {}",
                    plugin.type_str()
                ),
            ));
            continue;
        };
        if name == CHAIN {
            errors.push(at(
                plugin_at,
                format!(
                    "[{t}] {prefix}.plugin: a step of a {what} cannot be a chain (list its steps here instead)"
                ),
            ));
            continue;
        }
        let Some(info) = catalog.find(StageKind::ScanMatcher, name) else {
            errors.push(at(
                plugin_at,
                format!(
                    "unknown scan matcher plugin `{name}` for {prefix}; available: {}",
                    if names.is_empty() {
                        "none".into()
                    } else {
                        names.join(", ")
                    }
                ),
            ));
            continue;
        };
        specs.push(ParamSpec::new(
            &format!("{prefix}.plugin"),
            name.to_owned(),
            "The plugin of this step",
        ));
        values
            .0
            .insert(format!("{prefix}.plugin"), ParamValue::Str(name.to_owned()));
        if let Some((library, library_at)) = step.library {
            match library.as_str() {
                Some(l) => {
                    specs.push(ParamSpec::new(
                        &format!("{prefix}.library"),
                        l.to_owned(),
                        "The plugin library of this step's plugin",
                    ));
                    values
                        .0
                        .insert(format!("{prefix}.library"), ParamValue::Str(l.to_owned()));
                }
                None => errors.push(at(
                    library_at,
                    format!(
                        "[{t}] {prefix}.library: expected string, found {}",
                        library.type_str()
                    ),
                )),
            }
        }
        for spec in &info.params {
            let mut s = spec.clone();
            s.name = format!("{prefix}.{}", spec.name);
            values.0.insert(s.name.clone(), spec.default.clone());
            specs.push(s);
        }
        for &(key, setting) in &step.keys {
            let Some(spec) = info.params.iter().find(|s| s.name == key) else {
                let valid: Vec<&str> = info.params.iter().map(|s| s.name.as_str()).collect();
                let host = if t == StageKind::ScanMatcher.table()
                    && host_keys(StageKind::ScanMatcher)
                        .iter()
                        .any(|h| h.name == key)
                {
                    format!(" (`{key}` is a key of [scan_matcher] itself, for the whole chain)")
                } else {
                    String::new()
                };
                errors.push(at(
                    &setting.origin,
                    format!(
                        "unknown key `{prefix}.{key}` for scan matcher plugin `{name}` (step {i} of the {what}){host}; valid keys: plugin, library{}{}",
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
                    values.0.insert(format!("{prefix}.{key}"), v);
                }
                Err(e) => errors.push(at(&setting.origin, format!("[{t}] {prefix}.{key}: {e}"))),
            }
        }
    }
    (specs, values)
}

/// The steps of a resolved chain as the stages the host builds, in order: each with its
/// plugin's info and its own keys (`steps.N.` taken off). The chain's host keys stay the
/// chain's.
pub fn chain_steps(
    chain: &ResolvedStage,
    catalog: &dyn PluginCatalog,
) -> Result<Vec<ResolvedStage>, String> {
    steps_of(&chain.params, catalog, CHAIN_STEPS)
}

/// The steps whose keys `params` holds under `steps.N.`, as stages to build.
pub(crate) fn steps_of(
    params: &ParamValues,
    catalog: &dyn PluginCatalog,
    of: StepsOf,
) -> Result<Vec<ResolvedStage>, String> {
    let StepsOf { table: t, what } = of;
    let mut steps: std::collections::BTreeMap<usize, (String, Option<String>, ParamValues)> =
        std::collections::BTreeMap::new();
    for (key, value) in &params.0 {
        let Some((STEPS, index, rest)) = split_step_key(key) else {
            if key.starts_with(&format!("{STEPS}.N.")) {
                // The placeholders `slam plugins` lists (a chain built from its defaults).
                continue;
            }
            return Err(format!(
                "[{t}]: `{key}` is not a step's key ({STEPS}.N.KEY with N = 0, 1, …)"
            ));
        };
        let step = steps.entry(index).or_default();
        match (rest, value) {
            ("plugin", ParamValue::Str(p)) => step.0 = p.clone(),
            ("library", ParamValue::Str(l)) => step.1 = Some(l.clone()),
            (k, v) => {
                step.2.0.insert(k.to_owned(), v.clone());
            }
        }
    }
    if steps.is_empty() {
        return Err(format!(
            "[{t}] has no steps: the {what} is built from the scan matchers of its [[{t}.{STEPS}]] tables"
        ));
    }
    if let Some((i, _)) = steps.keys().enumerate().find(|(i, k)| i != *k) {
        return Err(format!(
            "[{t}] {STEPS}.{i}: the {what}'s steps are numbered 0, 1, … without gaps, and it has no step {i}"
        ));
    }
    steps
        .into_values()
        .enumerate()
        .map(|(i, (plugin, library, params))| {
            let info: PluginInfo =
                catalog
                    .find(StageKind::ScanMatcher, &plugin)
                    .ok_or_else(|| {
                        format!("[{t}] {STEPS}.{i}: unknown scan matcher plugin `{plugin}`")
                    })?;
            Ok(ResolvedStage {
                kind: StageKind::ScanMatcher,
                plugin,
                library,
                info,
                params,
                host: ParamValues::default(),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{PipelineDoc, resolve};

    /// Every stage has plugin `p`; the scan matchers are also `chain`, `lsq` and `mc`.
    struct Catalog;
    impl PluginCatalog for Catalog {
        fn find(&self, kind: StageKind, name: &str) -> Option<PluginInfo> {
            let params = match (kind, name) {
                (_, "p") => vec![],
                (StageKind::ScanMatcher, "chain") => vec![ParamSpec::new(
                    "steps.N.plugin",
                    String::new(),
                    "placeholder",
                )],
                (StageKind::ScanMatcher, "lsq") => vec![
                    ParamSpec::new("max_iterations", 20u32, "").range(1.0, 1000.0),
                    ParamSpec::new("weight", 1.0f64, "").range(0.0, 10.0),
                ],
                (StageKind::ScanMatcher, "mc") => {
                    vec![ParamSpec::new("sigma_xy", 0.1f64, "").range(0.0, 10.0)]
                }
                _ => return None,
            };
            Some(PluginInfo {
                kind,
                name: name.into(),
                version: "1".into(),
                summary: String::new(),
                params,
                capabilities: Default::default(),
            })
        }
        fn names(&self, kind: StageKind) -> Vec<String> {
            match kind {
                StageKind::ScanMatcher => vec!["p", "chain", "lsq", "mc"],
                _ => vec!["p"],
            }
            .into_iter()
            .map(String::from)
            .collect()
        }
    }

    const OTHERS: &str = "[tracker]\nplugin = \"p\"\n[cell_model]\nplugin = \"p\"\n[fusion]\nplugin = \"p\"\n[map_store]\nplugin = \"p\"\n[optimizer]\nplugin = \"p\"\n";

    /// Lines 11–22 of the file: `[scan_matcher]` and two steps.
    const CHAIN_FILE: &str = "[scan_matcher]\nplugin = \"chain\"\nretry_below = 0.2\n\n# coarse\n[[scan_matcher.steps]]\nplugin = \"mc\"\nsigma_xy = 0.5\n\n[[scan_matcher.steps]]\nplugin = \"lsq\"\nmax_iterations = 7\n";

    fn write(dir: &std::path::Path, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn load(text: &str) -> (tempfile::TempDir, PipelineDoc) {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "pipe.toml", &format!("{OTHERS}{text}"));
        let d = PipelineDoc::load(&p).unwrap();
        (dir, d)
    }

    fn errors(text: &str, overrides: &[&str]) -> String {
        let (_d, mut doc) = load(text);
        for o in overrides {
            doc.apply_override(o).unwrap();
        }
        resolve(&doc, &Catalog).unwrap_err().to_string()
    }

    #[test]
    fn steps_resolve_under_their_indices_with_defaults_and_round_trip() {
        let (_d, doc) = load(CHAIN_FILE);
        let r = resolve(&doc, &Catalog).unwrap();
        let m = r.stage(StageKind::ScanMatcher);
        assert_eq!(m.plugin, "chain");
        let keys: Vec<&str> = m.params.0.keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            [
                "steps.0.plugin",
                "steps.0.sigma_xy",
                "steps.1.max_iterations",
                "steps.1.plugin",
                "steps.1.weight"
            ]
        );
        assert_eq!(m.params.0["steps.0.sigma_xy"], ParamValue::Float(0.5));
        assert_eq!(m.params.0["steps.1.max_iterations"], ParamValue::Int(7));
        assert_eq!(m.params.0["steps.1.weight"], ParamValue::Float(1.0));
        assert_eq!(m.host.0["retry_below"], ParamValue::Float(0.2));
        // The resolved chain declares its steps' keys, so sweeps know they apply.
        let declared: Vec<&str> = m.info.params.iter().map(|s| s.name.as_str()).collect();
        assert!(declared.contains(&"steps.1.max_iterations"), "{declared:?}");
        // The steps as the host builds them.
        let steps = chain_steps(m, &Catalog).unwrap();
        assert_eq!(steps.len(), 2);
        assert_eq!(
            (steps[0].plugin.as_str(), steps[1].plugin.as_str()),
            ("mc", "lsq")
        );
        assert_eq!(steps[1].params.0["max_iterations"], ParamValue::Int(7));
        assert_eq!(steps[1].params.0.len(), 2);
        // The written pipeline holds the steps as [[scan_matcher.steps]] and reads back the same.
        let text = r.to_toml_string();
        assert!(text.contains("[[scan_matcher.steps]]"), "{text}");
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "again.toml", &text);
        let again = resolve(&PipelineDoc::load(&p).unwrap(), &Catalog).unwrap();
        assert_eq!(again.stages, r.stages);
    }

    #[test]
    fn set_addresses_a_steps_key_switches_its_plugin_and_adds_steps() {
        let (_d, mut doc) = load(CHAIN_FILE);
        doc.apply_override("scan_matcher.steps.1.max_iterations=3")
            .unwrap();
        doc.apply_override("scan_matcher.steps.2.plugin=lsq")
            .unwrap();
        doc.apply_override("scan_matcher.steps.0.plugin=lsq")
            .unwrap();
        let r = resolve(&doc, &Catalog).unwrap();
        let p = &r.stage(StageKind::ScanMatcher).params.0;
        assert_eq!(p["steps.1.max_iterations"], ParamValue::Int(3));
        // Step 0 switched to another plugin: mc's sigma_xy went with it.
        assert_eq!(p["steps.0.plugin"], ParamValue::Str("lsq".into()));
        assert!(!p.contains_key("steps.0.sigma_xy"));
        assert_eq!(p["steps.2.max_iterations"], ParamValue::Int(20));
        // An out-of-range value from the command line names the override.
        let e = errors(CHAIN_FILE, &["scan_matcher.steps.1.max_iterations=0"]);
        assert!(
            e.starts_with("--set scan_matcher.steps.1.max_iterations=0: [scan_matcher] steps.1.max_iterations: 0 is out of range [1, 1000]"),
            "{e}"
        );
    }

    #[test]
    fn a_file_that_writes_steps_replaces_the_steps_it_extends() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "base.toml", &format!("{OTHERS}{CHAIN_FILE}"));
        let child = write(
            dir.path(),
            "child.toml",
            "extends = \"base.toml\"\n[[scan_matcher.steps]]\nplugin = \"lsq\"\n",
        );
        let r = resolve(&PipelineDoc::load(&child).unwrap(), &Catalog).unwrap();
        let m = r.stage(StageKind::ScanMatcher);
        assert_eq!(chain_steps(m, &Catalog).unwrap().len(), 1);
        assert_eq!(m.params.0["steps.0.plugin"], ParamValue::Str("lsq".into()));
        assert_eq!(m.host.0["retry_below"], ParamValue::Float(0.2), "kept");
        // Switching the table to another plugin drops the steps.
        let other = write(
            dir.path(),
            "other.toml",
            "extends = \"base.toml\"\n[scan_matcher]\nplugin = \"mc\"\n",
        );
        let r = resolve(&PipelineDoc::load(&other).unwrap(), &Catalog).unwrap();
        let keys: Vec<&String> = r.stage(StageKind::ScanMatcher).params.0.keys().collect();
        assert_eq!(keys, ["sigma_xy"]);
    }

    #[test]
    fn errors_name_the_file_line_and_the_steps_key() {
        let bad = CHAIN_FILE
            .replace("sigma_xy = 0.5", "sigma_xy = \"wide\"\nsigmaxy = 1")
            .replace(
                "max_iterations = 7",
                "max_iterations = 0\nretry_below = 0.5",
            );
        let e = errors(&bad, &[]);
        let lines: Vec<&str> = e.lines().collect();
        assert_eq!(lines.len(), 4, "{e}");
        assert!(
            e.contains(
                "pipe.toml:18:1: [scan_matcher] steps.0.sigma_xy: expected float, found string"
            ),
            "{e}"
        );
        assert!(
            e.contains("pipe.toml:19:1: unknown key `steps.0.sigmaxy` for scan matcher plugin `mc` (step 0 of the chain); valid keys: plugin, library, sigma_xy"),
            "{e}"
        );
        assert!(
            e.contains(
                "pipe.toml:23:1: [scan_matcher] steps.1.max_iterations: 0 is out of range [1, 1000]"
            ),
            "{e}"
        );
        assert!(
            e.contains("pipe.toml:24:1: unknown key `steps.1.retry_below` for scan matcher plugin `lsq` (step 1 of the chain) (`retry_below` is a key of [scan_matcher] itself, for the whole chain)"),
            "{e}"
        );
        // Unknown plugins, chains in chains, steps without a plugin.
        let e = errors(&CHAIN_FILE.replace("\"mc\"", "\"mcc\""), &[]);
        assert!(
            e.contains("pipe.toml:17:10: unknown scan matcher plugin `mcc` for steps.0; available: lsq, mc, p"),
            "{e}"
        );
        let e = errors(&CHAIN_FILE.replace("\"mc\"", "\"chain\""), &[]);
        assert!(
            e.contains("pipe.toml:17:10: [scan_matcher] steps.0.plugin: a step of a chain cannot be a chain"),
            "{e}"
        );
        let e = errors(&CHAIN_FILE.replace("plugin = \"lsq\"\n", ""), &[]);
        assert!(
            e.contains("pipe.toml:21:1: [scan_matcher] steps.1 has no `plugin` key"),
            "{e}"
        );
        let e = errors(CHAIN_FILE, &["scan_matcher.steps.3.weight=2"]);
        assert!(
            e.contains("--set scan_matcher.steps.3.weight=2: [scan_matcher] steps.2: the chain's steps are numbered 0, 1, … without gaps, and it has no step 2"),
            "{e}"
        );
    }

    #[test]
    fn steps_belong_to_chains_and_chains_need_steps() {
        let e = errors("[scan_matcher]\nplugin = \"chain\"\n", &[]);
        assert!(
            e.contains("pipe.toml:11:2: [scan_matcher] plugin `chain` needs its steps: one [[scan_matcher.steps]] table per matcher"),
            "{e}"
        );
        let e = errors(
            "[scan_matcher]\nplugin = \"chain\"\nsteps = 2\nsigma_xy = 1\n",
            &[],
        );
        assert!(
            e.contains("pipe.toml:13:1: [scan_matcher] steps: expected the chain's steps as an array of tables"),
            "{e}"
        );
        assert!(
            e.contains("pipe.toml:14:1: unknown key `sigma_xy` for scan matcher plugin `chain` (a step's keys go in its [[scan_matcher.steps]] table); valid keys: plugin, retry_below"),
            "{e}"
        );
        let e = errors(&CHAIN_FILE.replace("\"chain\"", "\"mc\""), &[]);
        assert!(
            e.contains("pipe.toml:17:10: unknown key `steps.0.plugin` for scan matcher plugin `mc`: only `[scan_matcher] plugin = \"chain\"` takes an array of tables"),
            "{e}"
        );
        let e = errors(CHAIN_FILE, &["scan_matcher.steps.4000000000.plugin=lsq"]);
        assert!(
            e.contains("--set scan_matcher.steps.4000000000.plugin=lsq: [scan_matcher] steps.4000000000.plugin: a chain has at most 64 steps"),
            "{e}"
        );
        let e = errors(CHAIN_FILE, &["scan_matcher.steps.N.plugin=lsq"]);
        assert!(
            e.contains("[scan_matcher] steps.N.plugin: expected the chain's steps"),
            "{e}"
        );
    }

    #[test]
    fn step_libraries_are_found_beside_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(
            dir.path(),
            "p.toml",
            "[scan_matcher]\nplugin = \"chain\"\n[[scan_matcher.steps]]\nplugin = \"x\"\nlibrary = \"lib/libx.so\"\n[[scan_matcher.steps]]\nplugin = \"y\"\nlibrary = \"y\"\n",
        );
        let doc = PipelineDoc::load(&p).unwrap();
        let libs: Vec<String> = doc.stages[&StageKind::ScanMatcher]
            .libraries()
            .map(|s| s.value.as_str().unwrap().to_owned())
            .collect();
        assert_eq!(
            libs,
            [
                dir.path().join("lib/libx.so").display().to_string(),
                "y".into()
            ]
        );
    }
}
