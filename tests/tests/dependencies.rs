//! The dependency rule of docs/architecture.md, checked on the workspace's manifests
//! (`cargo metadata --no-deps`): a crate under `plugins/` depends only on framework crates,
//! never on another plugin (the cdylib wrapper `X-dylib` of plugin `X` excepted; a plugin's
//! tests may take another plugin as a fixture, a dev-dependency); a crate under `framework/`
//! depends on no plugin, not even in its tests, except `slam-host`, which registers the
//! built-ins.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;

/// Where a workspace crate lives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Layer {
    Framework,
    Plugin,
    Other,
}

/// The crate allowed to depend on plugins: it links the built-ins into the registry.
const REGISTERS_BUILTINS: &str = "slam-host";

fn metadata() -> Value {
    let out = std::process::Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(slam_tests::repo_root())
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON")
}

/// Every edge that breaks the rule, one sentence each naming both ends.
fn violations(metadata: &Value) -> Vec<String> {
    let root = PathBuf::from(metadata["workspace_root"].as_str().expect("workspace_root"));
    let packages = metadata["packages"].as_array().expect("packages");
    // name → (layer, directory relative to the root)
    let mut crates: BTreeMap<String, (Layer, PathBuf)> = BTreeMap::new();
    for p in packages {
        let manifest = Path::new(p["manifest_path"].as_str().expect("manifest_path"));
        let dir = manifest
            .parent()
            .expect("a manifest's directory")
            .strip_prefix(&root)
            .expect("workspace crates are under the root")
            .to_path_buf();
        let layer = if dir.starts_with("plugins") {
            Layer::Plugin
        } else if dir.starts_with("framework") {
            Layer::Framework
        } else {
            Layer::Other
        };
        crates.insert(p["name"].as_str().expect("name").to_owned(), (layer, dir));
    }
    let mut bad = Vec::new();
    for p in packages {
        let name = p["name"].as_str().expect("name");
        let (layer, dir) = &crates[name];
        for d in p["dependencies"].as_array().expect("dependencies") {
            let dep = d["name"].as_str().expect("dependency name");
            // Only workspace crates (path dependencies) can be plugins.
            if d.get("path").is_none() {
                continue;
            }
            let Some((Layer::Plugin, dep_dir)) = crates.get(dep) else {
                continue;
            };
            let kind = d["kind"].as_str().unwrap_or("normal");
            let allowed = match layer {
                Layer::Plugin => kind == "dev" || name == format!("{dep}-dylib"),
                Layer::Framework => name == REGISTERS_BUILTINS && kind == "normal",
                Layer::Other => true,
            };
            if !allowed {
                let what = match layer {
                    Layer::Plugin => "a plugin may depend only on framework crates",
                    _ => "only slam-host, which registers the built-ins, may depend on plugins",
                };
                bad.push(format!(
                    "{} ({name}) depends on plugin {dep} ({}) [{kind} dependency]: {what}",
                    dir.display(),
                    dep_dir.display()
                ));
            }
        }
    }
    bad
}

#[test]
fn plugins_depend_only_on_framework_crates_and_framework_crates_on_no_plugin() {
    let bad = violations(&metadata());
    assert!(
        bad.is_empty(),
        "dependency rule (docs/architecture.md, \"Dependencies\") broken:\n{}",
        bad.join("\n")
    );
}

/// The check sees a forbidden edge: the real manifests with a plugin → plugin, a framework →
/// plugin and a framework → plugin dev-dependency added.
#[test]
fn a_forbidden_edge_is_named() {
    let mut m = metadata();
    let optimizer_none_path = m["packages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "optimizer-none")
        .map(|p| {
            let manifest = p["manifest_path"].as_str().unwrap();
            Path::new(manifest).parent().unwrap().display().to_string()
        })
        .expect("optimizer-none is a workspace crate");
    let edge = |kind: Value| {
        serde_json::json!({
            "name": "optimizer-none",
            "kind": kind,
            "path": optimizer_none_path,
        })
    };
    for p in m["packages"].as_array_mut().unwrap() {
        let added = match p["name"].as_str().unwrap() {
            "optimizer-sparse" | "slam-posegraph" => edge(Value::Null),
            "slam-engine" => edge("dev".into()),
            _ => continue,
        };
        p["dependencies"].as_array_mut().unwrap().push(added);
    }
    let bad = violations(&m);
    assert_eq!(bad.len(), 3, "{bad:#?}");
    for (from, kind) in [
        ("plugins/optimizer-sparse (optimizer-sparse)", "normal"),
        ("framework/slam-posegraph (slam-posegraph)", "normal"),
        ("framework/slam-engine (slam-engine)", "dev"),
    ] {
        let want = format!(
            "{from} depends on plugin optimizer-none (plugins/optimizer-none) [{kind} dependency]"
        );
        assert!(bad.iter().any(|b| b.starts_with(&want)), "{want}: {bad:#?}");
    }
}
