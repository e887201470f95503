//! `slam conformance`: runs the conformance checks against plugins.

use std::path::PathBuf;

use clap::Args;
use slam_core::StageKind;
use slam_host::{PluginOrigin, Registry};

#[derive(Args, Clone, Debug)]
pub struct ConformanceArgs {
    /// Plugin libraries to load and check (every plugin they export).
    pub libraries: Vec<PathBuf>,
    /// Check only this plugin: `KIND/NAME`, e.g. `scan_matcher/monte_carlo` (repeatable). Without
    /// libraries, built-in plugins can be named this way.
    #[arg(long = "plugin", value_name = "KIND/NAME")]
    pub plugins: Vec<String>,
    /// Print the reports as JSON.
    #[arg(long)]
    pub json: bool,
}

fn parse_subject(s: &str) -> Result<(StageKind, String), String> {
    let (kind, name) = s.split_once('/').ok_or_else(|| {
        format!("--plugin `{s}`: expected KIND/NAME, e.g. scan_matcher/monte_carlo")
    })?;
    let kind = StageKind::from_table(kind).ok_or_else(|| {
        let kinds: Vec<&str> = StageKind::ALL.iter().map(|k| k.table()).collect();
        format!(
            "--plugin `{s}`: unknown stage kind `{kind}` (kinds: {})",
            kinds.join(", ")
        )
    })?;
    Ok((kind, name.to_owned()))
}

/// Returns whether every checked plugin conforms.
pub fn conformance(a: &ConformanceArgs, verbose: bool) -> Result<bool, String> {
    let subjects = a
        .plugins
        .iter()
        .map(|s| parse_subject(s))
        .collect::<Result<Vec<_>, _>>()?;
    if a.libraries.is_empty() && subjects.is_empty() {
        return Err(
            "name plugin libraries to check, or built-in plugins with --plugin KIND/NAME".into(),
        );
    }
    let mut registry = Registry::with_builtins();
    let mut from_libraries = Vec::new();
    for lib in &a.libraries {
        registry
            .load_library(lib, verbose)
            .map_err(|e| e.to_string())?;
        from_libraries.push(lib.canonicalize().unwrap_or_else(|_| lib.clone()));
    }
    for (kind, name) in &subjects {
        if registry.origin(*kind, name).is_none() {
            return Err(format!("no {kind} plugin `{name}` is available"));
        }
    }
    let reports = slam_conformance::check_all(&registry, |kind, name| {
        if !subjects.is_empty() {
            return subjects.iter().any(|(k, n)| *k == kind && n == name);
        }
        matches!(registry.origin(kind, name), Some(PluginOrigin::Library(p)) if from_libraries.contains(p))
    });
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&reports).map_err(|e| e.to_string())?
        );
    } else {
        for r in &reports {
            println!("{r}");
        }
    }
    Ok(reports.iter().all(|r| r.passed()))
}
