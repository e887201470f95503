//! Finding and loading plugin libraries.

use std::path::{Path, PathBuf};

use abi_stable::StableAbi;
use abi_stable::abi_stability::abi_checking::{
    AbiInstability, AbiInstabilityError, AbiInstabilityErrors, check_layout_compatibility,
};
use abi_stable::library::{LibraryError, lib_header_from_path};
use abi_stable::std_types::RStr;
use abi_stable::type_layout::TLFieldOrFunction;
use slam_abi::{SlamPluginLibRef, import};
use slam_core::contract::{CONTRACT, Contract};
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

/// abi_stable's layout errors in one phrase: differing package versions once per package
/// (with how many types they affect and one of them), other differences by type and field,
/// the first three of them.
pub(crate) fn summarize_layout_errors(errors: &AbiInstabilityErrors) -> String {
    // (package, host's version, library's version), types, the first type and where.
    let mut versions: Vec<((String, String, String), usize, String)> = Vec::new();
    let mut others: Vec<(u8, String)> = Vec::new();
    for e in errors.errors.iter() {
        let (ty, at) = location(errors, e);
        for err in e.errs.iter() {
            if let AbiInstability::PackageVersion(v) = err {
                let package = e
                    .stack_trace
                    .last()
                    .map_or(errors.interface.package(), |f| match &f.expected {
                        TLFieldOrFunction::Field(f) => f.layout().package(),
                        TLFieldOrFunction::Function(_) => errors.interface.package(),
                    })
                    .to_string();
                let key = (package, v.expected.to_string(), v.found.to_string());
                match versions.iter_mut().find(|(k, ..)| *k == key) {
                    Some(g) => g.1 += 1,
                    None => versions.push((key, 1, format!("`{ty}`{at}"))),
                }
                continue;
            }
            let line = format!("`{ty}`{at}: {}", instability(err));
            if !others.iter().any(|(_, l)| *l == line) {
                others.push((rank(err), line));
            }
        }
    }
    let mut parts: Vec<String> = versions
        .into_iter()
        .map(|((package, ours, theirs), n, ty)| {
            format!(
                "its {package} is version {theirs}, this host's is {ours} ({n} type{} from it, e.g. {ty})",
                if n == 1 { "" } else { "s" }
            )
        })
        .collect();
    // What names a field or type first: sizes follow from those.
    others.sort_by_key(|(r, _)| *r);
    const SHOWN: usize = 3;
    let more = others.len().saturating_sub(SHOWN);
    parts.extend(others.into_iter().take(SHOWN).map(|(_, l)| l));
    if more > 0 {
        parts.push(format!(
            "and {more} more difference{}",
            if more == 1 { "" } else { "s" }
        ));
    }
    if parts.is_empty() {
        "layout mismatch".to_owned()
    } else {
        parts.join("; ")
    }
}

/// The type an error is about and the field path that reaches it from the root module
/// (" at `create_tracker.…`"; empty for the root module itself).
fn location(errors: &AbiInstabilityErrors, e: &AbiInstabilityError) -> (String, String) {
    let names: Vec<&str> = e
        .stack_trace
        .iter()
        .map(|f| match &f.expected {
            TLFieldOrFunction::Field(f) => f.name(),
            TLFieldOrFunction::Function(f) => f.name.as_str(),
        })
        // The root module is reached through its prefix reference's field `0`.
        .skip_while(|n| *n == "0")
        .collect();
    let ty = match e.stack_trace.last().map(|f| &f.expected) {
        Some(TLFieldOrFunction::Field(f)) => f.layout().name().to_owned(),
        Some(TLFieldOrFunction::Function(f)) => format!("fn {}", f.name),
        None => errors.interface.name().to_owned(),
    };
    let at = if names.is_empty() {
        String::new()
    } else {
        format!(" (at `{}`)", names.join("."))
    };
    (ty, at)
}

/// Which differences a summary shows first: those that name a field, a variant or a type.
fn rank(err: &AbiInstability) -> u8 {
    use AbiInstability as A;
    match err {
        A::UnexpectedField(_) | A::UnexpectedVariant(_) | A::Name(_) | A::Package(_) => 0,
        A::FieldCountMismatch(_) | A::TooManyVariants(_) | A::MismatchedPrimitive(_) => 1,
        _ => 2,
    }
}

/// One layout difference, host's value first.
fn instability(err: &AbiInstability) -> String {
    use AbiInstability as A;
    let ef = |what: &str, e: &dyn std::fmt::Display, f: &dyn std::fmt::Display| {
        format!("{what}: this host has {e}, the library {f}")
    };
    match err {
        A::Name(v) => ef("another type", &v.expected, &v.found),
        A::Package(v) => ef("another package", &v.expected, &v.found),
        A::Size(v) => ef("another size", &v.expected, &v.found),
        A::Alignment(v) => ef("another alignment", &v.expected, &v.found),
        A::FieldCountMismatch(v) => ef("another number of fields", &v.expected, &v.found),
        A::UnexpectedField(v) => ef(
            "another field",
            &format!("`{}`", v.expected.name()),
            &format!("`{}`", v.found.name()),
        ),
        A::FieldLifetimeMismatch(v) => ef(
            "a field with other lifetimes",
            &format!("`{}`", v.expected.name()),
            &format!("`{}`", v.found.name()),
        ),
        A::TooManyVariants(v) => ef("another number of variants", &v.expected, &v.found),
        A::UnexpectedVariant(v) => ef("another variant", &v.expected, &v.found),
        A::MismatchedPrefixSize(v) => ef("another prefix length", &v.expected, &v.found),
        A::MismatchedPrimitive(v) => ef(
            "another primitive",
            &format!("{:?}", v.expected),
            &format!("{:?}", v.found),
        ),
        A::GenericParamCount(v) => ef(
            "another number of generic parameters",
            &v.expected,
            &v.found,
        ),
        A::FnQualifierMismatch(v) => format!("function `{}` has other qualifiers", v.expected.name),
        A::FnLifetimeMismatch(v) => format!("function `{}` has other lifetimes", v.expected.name),
        A::PackageVersion(v) => ef("another package version", &v.expected, &v.found),
        other => {
            // The variant's name, without its (long) payload.
            let d = format!("{other:?}");
            let name = d
                .split(['(', ' ', '{'])
                .next()
                .unwrap_or_default()
                .to_owned();
            format!("layout mismatch ({name})")
        }
    }
}

pub(crate) fn load(path: &Path, verbose: bool) -> std::result::Result<SlamPluginLibRef, String> {
    if !path.is_file() {
        return Err(format!(
            "cannot load plugin library {}: no such file",
            path.display()
        ));
    }
    let header = lib_header_from_path(path).map_err(|e| describe_load_error(path, &e, verbose))?;
    let lib = header
        .init_root_module::<SlamPluginLibRef>()
        .map_err(|e| match (&e, header.layout()) {
            // abi_stable's error is text by now (over a thousand lines, one `Error:` per
            // nested type); checking again gives the structured errors to summarise.
            (LibraryError::AbiInstability(_), Some(found)) if !verbose => {
                match check_layout_compatibility(<SlamPluginLibRef as StableAbi>::LAYOUT, found) {
                    Err(errors) => format!(
                        "cannot load plugin library {}: it was built against an incompatible version of the plugin ABI: {}; rebuild it against this slam-abi and slam-core (details with --verbose)",
                        path.display(),
                        summarize_layout_errors(&errors)
                    ),
                    Ok(()) => describe_load_error(path, &e, verbose),
                }
            }
            _ => describe_load_error(path, &e, verbose),
        })?;
    check_contract(path, &lib.contract())?;
    Ok(lib)
}

/// Refuses a library whose slam-core contract fingerprint differs from the host's: the
/// layouts matched, but its compiled code reads grids (or other conventions) otherwise.
pub(crate) fn check_contract(path: &Path, theirs: &Contract) -> std::result::Result<(), String> {
    let differences = theirs.differences(&CONTRACT);
    if differences.is_empty() {
        return Ok(());
    }
    Err(format!(
        "cannot load plugin library {}: it was built against slam-core {}: rebuild the plugin against this slam-core",
        path.display(),
        differences.join(", and ")
    ))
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
