//! `slam new-plugin KIND NAME`: writes an out-of-tree plugin crate that compiles, exports its
//! plugin as a cdylib and tests itself with the conformance checks.

use std::path::{Path, PathBuf};

use clap::Args;
use slam_core::StageKind;
use slam_host::Registry;

#[derive(Args, Clone, Debug)]
pub struct NewPluginArgs {
    /// Stage kind: `tracker`, `scan_matcher`, `cell_model`, `fusion`, `map_store` or
    /// `optimizer`.
    pub kind: String,
    /// Plugin name, as pipelines will name it: lower case, digits and `_`, starting with a
    /// letter (also the library's name: `libNAME.so`).
    pub name: String,
    /// Directory to create (must not exist or be empty). Default: `./NAME` with `_` as `-`.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// The framework's source tree, whose `framework/slam-core`, `slam-abi` and
    /// `slam-conformance-core` the crate depends on by path. Default: the tree this `slam` was
    /// built from.
    #[arg(long, value_name = "DIR")]
    pub framework: Option<PathBuf>,
}

/// The stage kinds a skeleton can be generated for, with what differs between them.
struct Template {
    kind: StageKind,
    lib_rs: &'static str,
    extra_dependencies: &'static str,
    /// A parameter of the template whose range excludes −1 (used by the generated test).
    range_key: &'static str,
    /// The reference pipeline the example pipeline extends.
    parent: &'static str,
    parent_name: &'static str,
}

/// One per stage kind, in [`StageKind::ALL`] order.
const TEMPLATES: [Template; 6] = [
    Template {
        kind: StageKind::Tracker,
        lib_rs: include_str!("../templates/tracker.rs.tmpl"),
        extra_dependencies: "",
        range_key: "min_travel",
        parent: "tinyslam.toml",
        parent_name: "tinySLAM",
    },
    Template {
        kind: StageKind::ScanMatcher,
        lib_rs: include_str!("../templates/matcher.rs.tmpl"),
        extra_dependencies: "",
        range_key: "step_xy",
        parent: "tinyslam.toml",
        parent_name: "tinySLAM",
    },
    Template {
        kind: StageKind::CellModel,
        lib_rs: include_str!("../templates/cells.rs.tmpl"),
        extra_dependencies: "",
        range_key: "miss_weight",
        parent: "tinyslam.toml",
        parent_name: "tinySLAM",
    },
    Template {
        kind: StageKind::Fusion,
        lib_rs: include_str!("../templates/fusion.rs.tmpl"),
        extra_dependencies: "",
        range_key: "max_correction",
        parent: "tinyslam.toml",
        parent_name: "tinySLAM",
    },
    Template {
        kind: StageKind::MapStore,
        lib_rs: include_str!("../templates/mapstore.rs.tmpl"),
        extra_dependencies: "",
        range_key: "resolution",
        parent: "tinyslam.toml",
        parent_name: "tinySLAM",
    },
    Template {
        kind: StageKind::Optimizer,
        lib_rs: include_str!("../templates/optimizer.rs.tmpl"),
        extra_dependencies: "nalgebra = \"0.35\"\n",
        range_key: "relative_tolerance",
        parent: "cartographer.toml",
        parent_name: "Cartographer",
    },
];

const CARGO_TOML: &str = include_str!("../templates/Cargo.toml.tmpl");
const CONFORMANCE_RS: &str = include_str!("../templates/conformance.rs.tmpl");
const PIPELINE_TOML: &str = include_str!("../templates/pipeline.toml.tmpl");
const README_MD: &str = include_str!("../templates/README.md.tmpl");

fn valid_name(name: &str) -> bool {
    let mut chars = name.chars();
    chars.next().is_some_and(|c| c.is_ascii_lowercase())
        && chars.all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        && !name.ends_with('_')
        && !name.contains("__")
}

/// `my_matcher` → `MyMatcher`.
fn type_name(name: &str) -> String {
    name.split('_')
        .map(|w| {
            let mut c = w.chars();
            c.next()
                .map(|f| f.to_ascii_uppercase().to_string() + c.as_str())
                .unwrap_or_default()
        })
        .collect()
}

/// The source tree this binary was built from, if it is still there.
fn default_framework() -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    root.join("framework/slam-core/Cargo.toml")
        .is_file()
        .then(|| root.canonicalize().ok())
        .flatten()
}

/// Writes the crate and returns its directory.
pub fn new_plugin(a: &NewPluginArgs) -> Result<PathBuf, String> {
    let kinds: Vec<&str> = TEMPLATES.iter().map(|t| t.kind.table()).collect();
    let template = StageKind::from_table(&a.kind)
        .and_then(|k| TEMPLATES.iter().find(|t| t.kind == k))
        .ok_or_else(|| {
            format!(
                "new-plugin: no skeleton for stage kind `{}` (kinds: {})",
                a.kind,
                kinds.join(", ")
            )
        })?;
    if !valid_name(&a.name) {
        return Err(format!(
            "new-plugin: `{}` is not a plugin name: use lower case letters, digits and single `_`, starting with a letter (e.g. my_matcher)",
            a.name
        ));
    }
    let clash = Registry::with_builtins()
        .plugins()
        .any(|(i, _)| i.kind == template.kind && i.name == a.name);
    if clash {
        return Err(format!(
            "new-plugin: a built-in {} plugin is already called `{}`; choose another name",
            template.kind, a.name
        ));
    }
    let framework = match &a.framework {
        Some(f) => f
            .canonicalize()
            .map_err(|e| format!("new-plugin: --framework {}: {e}", f.display()))?,
        None => default_framework().ok_or_else(|| {
            "new-plugin: the framework's source tree is not where this slam was built; name it with --framework DIR".to_owned()
        })?,
    };
    if !framework.join("framework/slam-core/Cargo.toml").is_file() {
        return Err(format!(
            "new-plugin: --framework {}: no framework/slam-core/Cargo.toml there",
            framework.display()
        ));
    }
    let framework_str = framework.to_str().ok_or_else(|| {
        format!(
            "new-plugin: the framework path {} is not UTF-8",
            framework.display()
        )
    })?;
    let package = a.name.replace('_', "-");
    let dir = a.dir.clone().unwrap_or_else(|| PathBuf::from(&package));
    if dir.exists()
        && std::fs::read_dir(&dir)
            .map_err(|e| format!("new-plugin: {}: {e}", dir.display()))?
            .next()
            .is_some()
    {
        return Err(format!(
            "new-plugin: {} exists and is not empty",
            dir.display()
        ));
    }

    let kind_text = template.kind.to_string();
    let fill = |text: &str| {
        text.replace("{{name}}", &a.name)
            .replace("{{Type}}", &type_name(&a.name))
            .replace("{{package}}", &package)
            .replace("{{kind}}", template.kind.table())
            .replace("{{Kind}}", &format!("{:?}", template.kind))
            .replace("{{kind_text}}", &kind_text)
            .replace("{{framework}}", framework_str)
            .replace("{{extra_dependencies}}", template.extra_dependencies)
            .replace("{{range_key}}", template.range_key)
            .replace("{{parent}}", template.parent)
            .replace("{{parent_name}}", template.parent_name)
            .replace(
                "{{parent_text}}",
                &format!(
                    "The framework's {} pipeline ({})",
                    template.parent_name, template.parent
                ),
            )
    };
    let files = [
        ("Cargo.toml", fill(CARGO_TOML)),
        ("src/lib.rs", fill(template.lib_rs)),
        ("tests/conformance.rs", fill(CONFORMANCE_RS)),
        ("pipeline.toml", fill(PIPELINE_TOML)),
        ("README.md", fill(README_MD)),
        (".gitignore", "/target\n".to_owned()),
    ];
    for (rel, text) in &files {
        let path = dir.join(rel);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .map_err(|e| format!("new-plugin: {}: {e}", parent.display()))?;
        }
        std::fs::write(&path, text).map_err(|e| format!("new-plugin: {}: {e}", path.display()))?;
    }
    // In the project's style whatever the name's length; without rustfmt the files are left
    // as written (they compile either way).
    let _ = std::process::Command::new("rustfmt")
        .args(["--edition", "2024"])
        .arg(dir.join("src/lib.rs"))
        .arg(dir.join("tests/conformance.rs"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status();
    // The framework's lock file: the plugin builds against the exact versions of the host's
    // dependencies (abi_stable checks the layout of what crosses the boundary).
    let lock = framework.join("Cargo.lock");
    if lock.is_file() {
        std::fs::copy(&lock, dir.join("Cargo.lock"))
            .map_err(|e| format!("new-plugin: {}: {e}", lock.display()))?;
    }
    Ok(dir)
}

pub fn run(a: &NewPluginArgs) -> Result<(), String> {
    let dir = new_plugin(a)?;
    println!(
        "created {} plugin `{}` in {}\n  cd {} && cargo test --release && cargo build --release\n  slam conformance {}",
        a.kind,
        a.name,
        dir.display(),
        dir.display(),
        Path::new("target/release")
            .join(slam_host::library_file_name(&a.name))
            .display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert!(valid_name("my_matcher2"));
        for bad in ["", "My", "2x", "a-b", "a__b", "a_", "ä"] {
            assert!(!valid_name(bad), "{bad}");
        }
        assert_eq!(type_name("my_dense_lm"), "MyDenseLm");
    }

    #[test]
    fn templates_have_no_unfilled_placeholders_after_filling() {
        let dir = tempfile::tempdir().unwrap();
        for t in &TEMPLATES {
            let target = dir.path().join(t.kind.table());
            new_plugin(&NewPluginArgs {
                kind: t.kind.table().into(),
                name: "my_plugin".into(),
                dir: Some(target.clone()),
                framework: None,
            })
            .unwrap();
            for f in [
                "Cargo.toml",
                "src/lib.rs",
                "tests/conformance.rs",
                "pipeline.toml",
                "README.md",
            ] {
                let text = std::fs::read_to_string(target.join(f)).unwrap();
                assert!(!text.contains("{{"), "{} {f}: {text}", t.kind);
            }
        }
        let target = dir.path().join("x");
        new_plugin(&NewPluginArgs {
            kind: "optimizer".into(),
            name: "my_opt".into(),
            dir: Some(target.clone()),
            framework: None,
        })
        .unwrap();
        // A second time into the same directory is refused.
        let e = new_plugin(&NewPluginArgs {
            kind: "optimizer".into(),
            name: "my_opt".into(),
            dir: Some(target),
            framework: None,
        })
        .unwrap_err();
        assert!(e.contains("not empty"), "{e}");
        let e = new_plugin(&NewPluginArgs {
            kind: "optimizer".into(),
            name: "none".into(),
            dir: None,
            framework: None,
        })
        .unwrap_err();
        assert!(e.contains("already called `none`"), "{e}");
        let e = new_plugin(&NewPluginArgs {
            kind: "matcher".into(),
            name: "x".into(),
            dir: None,
            framework: None,
        })
        .unwrap_err();
        assert!(
            e.contains("kinds: tracker, scan_matcher, cell_model, fusion, map_store, optimizer"),
            "{e}"
        );
    }
}
