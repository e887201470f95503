//! `slam conformance`: runs the conformance checks against plugins.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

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
    /// Seconds one plugin's checks may take before it is stopped and reported as hanging.
    #[arg(long, value_name = "SECONDS", default_value_t = 600)]
    pub timeout: u64,
    /// Check in this process (each plugin is otherwise checked in a child process, so that
    /// one that aborts or hangs is reported, not fatal).
    #[arg(long, hide = true)]
    pub in_process: bool,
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
    let selected = |kind: StageKind, name: &str| {
        if !subjects.is_empty() {
            return subjects.iter().any(|(k, n)| *k == kind && n == name);
        }
        matches!(registry.origin(kind, name), Some(PluginOrigin::Library(p)) if from_libraries.contains(p))
    };
    if !a.in_process {
        let chosen: Vec<(StageKind, String, String)> = registry
            .plugins()
            .filter(|(i, _)| selected(i.kind, &i.name))
            .map(|(i, o)| (i.kind, i.name.clone(), o.to_string()))
            .collect();
        if !a.json && chosen.iter().any(|(k, _, _)| *k != StageKind::Optimizer) {
            print!("{}", reference_text(&registry, verbose)?);
        }
        return in_children(a, &chosen, verbose);
    }
    let reports = slam_conformance::check_all(&registry, selected);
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

/// What the pipeline-level checks run on: the reference pipeline's file and stages (with
/// `--verbose`, the whole resolved pipeline).
fn reference_text(registry: &Registry, verbose: bool) -> Result<String, String> {
    let p = slam_conformance::reference_pipeline(registry, &[])?;
    let stages: Vec<String> = p
        .stages
        .iter()
        .map(|s| format!("{} {}", s.kind.table(), s.plugin))
        .collect();
    let mut out = format!(
        "reference pipeline: {} (as built into this slam; each checked stage replaces its own, \
         with its defaults)\n  {}\n",
        slam_conformance::REFERENCE_PIPELINE,
        stages.join(", ")
    );
    if verbose {
        for line in p.to_toml_string().lines() {
            out.push_str(&format!("  | {line}\n"));
        }
    }
    out.push('\n');
    Ok(out)
}

/// Checks each plugin in a child process (`slam conformance --in-process --plugin K/N`), so
/// that a plugin that aborts the process or never returns is reported as failing, with the
/// others still checked.
fn in_children(
    a: &ConformanceArgs,
    chosen: &[(StageKind, String, String)],
    verbose: bool,
) -> Result<bool, String> {
    let exe =
        std::env::current_exe().map_err(|e| format!("cannot find the slam executable: {e}"))?;
    let limit = Duration::from_secs(a.timeout);
    let mut all_pass = true;
    let mut json = Vec::new();
    for (kind, name, origin) in chosen {
        let mut cmd = Command::new(&exe);
        cmd.arg("conformance")
            .args(&a.libraries)
            .arg("--in-process")
            .arg("--plugin")
            .arg(format!("{}/{name}", kind.table()))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        if a.json {
            cmd.arg("--json");
        }
        if verbose {
            cmd.arg("--verbose");
        }
        let mut child = cmd
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", exe.display()))?;
        // Drained while waiting: a child blocked on a full pipe would look like a hang.
        let stdout = drain(child.stdout.take());
        let stderr = drain(child.stderr.take());
        let ended = crate::child::wait(&mut child, Some(limit))
            .map_err(|e| format!("waiting for the check of {kind} plugin `{name}`: {e}"))?;
        let (out, err) = (join(stdout), join(stderr));
        let code = ended.status.code();
        if !ended.timed_out && matches!(code, Some(0) | Some(1)) {
            all_pass &= code == Some(0);
            if a.json {
                let v: serde_json::Value = serde_json::from_str(&out).map_err(|e| {
                    format!("the check of {kind} plugin `{name}` printed no report: {e}")
                })?;
                json.extend(v.as_array().cloned().unwrap_or_default());
            } else {
                print!("{out}");
            }
            continue;
        }
        all_pass = false;
        let how = if ended.timed_out {
            format!(
                "did not finish within {} s (--timeout) and was stopped",
                a.timeout
            )
        } else {
            format!(
                "ended the checking process ({})",
                crate::child::describe(ended.status)
            )
        };
        let said = crate::child::last_error(&err)
            .map(|l| format!(": {l}"))
            .unwrap_or_default();
        let detail = format!("the plugin {how}{said}");
        if a.json {
            json.push(serde_json::json!({
                "kind": kind.to_string(),
                "plugin": name,
                "origin": origin,
                "checks": [{"name": "runs to completion", "outcome": "failed", "detail": detail}],
            }));
        } else {
            println!(
                "{kind} plugin `{name}` ({origin}): FAILS\n  FAIL {:<32} {detail}\n",
                "runs to completion"
            );
        }
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json).map_err(|e| e.to_string())?
        );
    }
    Ok(all_pass)
}

fn drain<R: Read + Send + 'static>(pipe: Option<R>) -> Option<std::thread::JoinHandle<String>> {
    pipe.map(|mut p| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = p.read_to_string(&mut s);
            s
        })
    })
}

fn join(h: Option<std::thread::JoinHandle<String>>) -> String {
    h.and_then(|h| h.join().ok()).unwrap_or_default()
}
