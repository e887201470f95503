//! Finding and loading plugin libraries.

use std::path::{Path, PathBuf};

use abi_stable::library::{LibraryError, lib_header_from_path};
use abi_stable::std_types::RStr;
use slam_abi::{SlamPluginLibRef, import};
use slam_core::params::ParamValues;
use slam_core::{PluginFactory, PluginInfo, Result, SlamError, Stage, StageKind};

/// Directories searched for a plugin library named without a path, in order: `--plugin-dir`
/// directories, `SLAM_PLUGIN_PATH` (`:`-separated), the executable's directory, and its
/// `plugins/` subdirectory.
#[derive(Clone, Debug, Default)]
pub struct SearchPath {
    pub dirs: Vec<PathBuf>,
}

impl SearchPath {
    pub fn standard(extra: &[PathBuf]) -> SearchPath {
        let mut dirs = extra.to_vec();
        if let Some(p) = std::env::var_os("SLAM_PLUGIN_PATH") {
            dirs.extend(std::env::split_paths(&p).filter(|d| !d.as_os_str().is_empty()));
        }
        if let Some(exe_dir) = std::env::current_exe()
            .ok()
            .and_then(|e| e.parent().map(Path::to_path_buf))
        {
            dirs.push(exe_dir.join("plugins"));
            dirs.insert(dirs.len() - 1, exe_dir);
        }
        SearchPath { dirs }
    }

    /// The file for a library given as a path (contains `/` or a file extension) or a name.
    pub fn locate(&self, library: &str) -> std::result::Result<PathBuf, String> {
        let as_path = Path::new(library);
        if slam_pipeline::names_a_file(library) {
            return if as_path.exists() {
                Ok(as_path.to_path_buf())
            } else {
                Err(format!("plugin library {library} does not exist"))
            };
        }
        let file = library_file_name(library);
        for d in &self.dirs {
            let p = d.join(&file);
            if p.exists() {
                return Ok(p);
            }
        }
        let dirs: Vec<String> = self.dirs.iter().map(|d| d.display().to_string()).collect();
        Err(format!(
            "plugin library `{library}` ({file}) not found in: {}",
            dirs.join(", ")
        ))
    }
}

/// `name` → `libname.so` (or the platform's equivalent).
pub fn library_file_name(name: &str) -> String {
    format!(
        "{}{name}{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    )
}

/// Keeps the lines of abi_stable's layout report that say what is wrong; the full report,
/// over a thousand lines, only when asked.
pub(crate) fn describe_load_error(path: &Path, e: &LibraryError, verbose: bool) -> String {
    let full = e.to_string();
    if verbose {
        return format!("cannot load plugin library {}: {full}", path.display());
    }
    let key: Vec<String> = full
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("Error:"))
        .map(|l| l.trim_start_matches("Error:").trim().to_owned())
        .collect();
    let reason = match e {
        LibraryError::AbiInstability(_) => format!(
            "it was built against an incompatible version of the plugin ABI ({}); rebuild it against this slam-abi (details with --verbose)",
            if key.is_empty() {
                "layout mismatch".to_owned()
            } else {
                key.join("; ")
            }
        ),
        LibraryError::IncompatibleVersionNumber {
            expected_version,
            actual_version,
            ..
        } => format!(
            "it was built against slam-abi {actual_version}, this host needs {expected_version}; rebuild it"
        ),
        // abi_stable's messages start with an empty line; the first line with text says what
        // went wrong (e.g. dlopen's reason).
        // e.g. "Could not open library at:\n\t<path>\nbecause:\n\t<dlopen's reason>".
        _ => {
            let lines: Vec<&str> = full
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .collect();
            match lines.iter().position(|l| *l == "because:") {
                Some(k) if k + 1 < lines.len() => lines[k + 1..].join(" "),
                _ if lines.is_empty() => "unknown error".to_owned(),
                _ => lines.join(" "),
            }
        }
    };
    format!("cannot load plugin library {}: {reason}", path.display())
}

pub(crate) fn load(path: &Path, verbose: bool) -> std::result::Result<SlamPluginLibRef, String> {
    if !path.is_file() {
        return Err(format!(
            "cannot load plugin library {}: no such file",
            path.display()
        ));
    }
    let header = lib_header_from_path(path).map_err(|e| describe_load_error(path, &e, verbose))?;
    header
        .init_root_module::<SlamPluginLibRef>()
        .map_err(|e| describe_load_error(path, &e, verbose))
}

/// Infos of every plugin in a loaded library.
pub(crate) fn infos(
    path: &Path,
    lib: SlamPluginLibRef,
) -> std::result::Result<Vec<PluginInfo>, String> {
    let infos = (lib.plugins())();
    infos
        .iter()
        .map(|i| {
            PluginInfo::try_from(i).map_err(|e| format!("plugin library {}: {e}", path.display()))
        })
        .collect()
}

/// A plugin that lives in a loaded library.
pub(crate) struct LibraryFactory {
    pub lib: SlamPluginLibRef,
    pub info: PluginInfo,
}

impl PluginFactory for LibraryFactory {
    fn info(&self) -> PluginInfo {
        self.info.clone()
    }

    fn create(&self, params: &ParamValues, seed: u64) -> Result<Stage> {
        let name = RStr::from_str(&self.info.name);
        let toml = params.to_toml_string();
        let p = RStr::from_str(&toml);
        let l = self.lib;
        let err = |e: abi_stable::std_types::RString| SlamError(e.into_string());
        let abi = match self.info.kind {
            StageKind::Tracker => slam_abi::export::StageAbi::Tracker(
                (l.create_tracker())(name, p, seed)
                    .into_result()
                    .map_err(err)?,
            ),
            StageKind::ScanMatcher => slam_abi::export::StageAbi::ScanMatcher(
                (l.create_scan_matcher())(name, p, seed)
                    .into_result()
                    .map_err(err)?,
            ),
            StageKind::CellModel => slam_abi::export::StageAbi::CellModel(
                (l.create_cell_model())(name, p, seed)
                    .into_result()
                    .map_err(err)?,
            ),
            StageKind::Fusion => slam_abi::export::StageAbi::Fusion(
                (l.create_fusion())(name, p, seed)
                    .into_result()
                    .map_err(err)?,
            ),
            StageKind::MapStore => slam_abi::export::StageAbi::MapStore(
                (l.create_map_store())(name, p, seed)
                    .into_result()
                    .map_err(err)?,
            ),
            StageKind::Optimizer => slam_abi::export::StageAbi::Optimizer(
                (l.create_optimizer())(name, p, seed)
                    .into_result()
                    .map_err(err)?,
            ),
        };
        Ok(import::from_abi(abi))
    }
}
