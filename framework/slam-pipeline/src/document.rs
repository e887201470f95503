//! Reading pipeline files into settings that remember where each value was written.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use slam_core::StageKind;
use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// Where a setting was written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Origin {
    File {
        path: PathBuf,
        line: usize,
        column: usize,
    },
    CommandLine(String),
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::File { path, line, column } => write!(f, "{}:{line}:{column}", path.display()),
            Origin::CommandLine(arg) => write!(f, "--set {arg}"),
        }
    }
}

/// A value and where it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Setting {
    pub value: toml::Value,
    pub origin: Origin,
}

/// One stage's table.
#[derive(Clone, Debug, PartialEq)]
pub struct StageTable {
    /// Where the table header was written (for errors about the table as a whole).
    pub origin: Origin,
    pub plugin: Option<Setting>,
    /// Path of a plugin library, relative to the file that names it.
    pub library: Option<Setting>,
    pub params: BTreeMap<String, Setting>,
}

/// A pipeline document after `extends` and overrides, before validation.
#[derive(Clone, Debug, PartialEq)]
pub struct PipelineDoc {
    /// The file that was loaded, then the files it extends.
    pub files: Vec<PathBuf>,
    pub name: Option<String>,
    pub description: Option<String>,
    pub stages: BTreeMap<StageKind, StageTable>,
    /// The `[loop_closure]` table, if a file or `--set` wrote one: the role's own keys and its
    /// steps (`steps.N.KEY`, as a chain's), no plugin of its own.
    pub loop_closure: Option<StageTable>,
    /// Parameters that a table lost because a later file or `--set` switched its plugin, in
    /// the order of the switches ([`crate::resolve`] warns about them).
    pub dropped: Vec<DroppedParams>,
}

/// What switching a table's plugin dropped: the parameters set for the previous plugin.
#[derive(Clone, Debug, PartialEq)]
pub struct DroppedParams {
    pub kind: StageKind,
    /// The plugin before the switch, and the one switched to.
    pub from: String,
    pub to: String,
    /// Where the switching `plugin =` was written.
    pub origin: Origin,
    pub params: BTreeMap<String, Setting>,
}

/// Keys allowed at the top level besides the stage tables.
pub const TOP_LEVEL_KEYS: [&str; 3] = ["extends", "name", "description"];

/// A one-line error with its location.
#[derive(Clone, Debug, PartialEq)]
pub struct LocatedError {
    pub origin: Origin,
    pub message: String,
}

impl fmt::Display for LocatedError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.origin, self.message)
    }
}

fn line_col(src: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(src.len());
    let before = &src[..offset];
    let line = before.matches('\n').count() + 1;
    let column = before.rfind('\n').map_or(offset, |nl| offset - nl - 1) + 1;
    (line, column)
}

struct Source<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Source<'_> {
    fn origin(&self, span: std::ops::Range<usize>) -> Origin {
        let (line, column) = line_col(self.text, span.start);
        Origin::File {
            path: self.path.to_path_buf(),
            line,
            column,
        }
    }

    fn error(&self, span: std::ops::Range<usize>, message: impl Into<String>) -> LocatedError {
        LocatedError {
            origin: self.origin(span),
            message: message.into(),
        }
    }
}

/// Converts a parsed value to a plain TOML value.
fn to_value(src: &Source<'_>, v: &Spanned<DeValue<'_>>) -> Result<toml::Value, LocatedError> {
    let bad = |what: &str| {
        src.error(
            v.span(),
            format!("cannot read {what} `{}`", &src.text[v.span()]),
        )
    };
    Ok(match v.get_ref() {
        DeValue::String(s) => toml::Value::String(s.to_string()),
        DeValue::Integer(i) => {
            let digits = i.as_str().replace('_', "");
            let digits = digits
                .trim_start_matches("0x")
                .trim_start_matches("0o")
                .trim_start_matches("0b");
            toml::Value::Integer(
                i64::from_str_radix(digits, i.radix()).map_err(|_| bad("integer"))?,
            )
        }
        DeValue::Float(x) => toml::Value::Float(
            x.as_str()
                .replace('_', "")
                .parse()
                .map_err(|_| bad("float"))?,
        ),
        DeValue::Boolean(b) => toml::Value::Boolean(*b),
        DeValue::Datetime(d) => toml::Value::Datetime(*d),
        DeValue::Array(a) => toml::Value::Array(
            a.iter()
                .map(|e| to_value(src, e))
                .collect::<Result<_, _>>()?,
        ),
        DeValue::Table(t) => toml::Value::Table(
            t.iter()
                .map(|(k, e)| Ok((k.get_ref().to_string(), to_value(src, e)?)))
                .collect::<Result<_, LocatedError>>()?,
        ),
    })
}

/// A library path as written in `file`: a file path relative to the file's directory, a
/// name (looked up on the plugin search path) as it is.
fn relative_to(file: &Path, library: &str) -> String {
    if names_a_file(library) && Path::new(library).is_relative() {
        file.parent()
            .unwrap_or(Path::new("."))
            .join(library)
            .to_string_lossy()
            .into_owned()
    } else {
        library.to_owned()
    }
}

/// The tables of a non-empty array of tables (`[[stage.steps]]`, or an inline array of
/// inline tables); None for any other value.
fn array_of_tables<'a, 'b>(v: &'a Spanned<DeValue<'b>>) -> Option<Vec<&'a DeTable<'b>>> {
    let DeValue::Array(a) = v.get_ref() else {
        return None;
    };
    let tables: Vec<&DeTable<'b>> = a
        .iter()
        .filter_map(|e| match e.get_ref() {
            DeValue::Table(t) => Some(t),
            _ => None,
        })
        .collect();
    (!a.is_empty() && tables.len() == a.len()).then_some(tables)
}

/// `name.N.key` (N a step index written without leading zeros) as (name, N, key): how an
/// array of tables' settings are named ([`StageTable::params`]).
pub fn split_step_key(key: &str) -> Option<(&str, usize, &str)> {
    let mut parts = key.splitn(3, '.');
    let (name, index, rest) = (parts.next()?, parts.next()?, parts.next()?);
    let canonical = !index.is_empty()
        && index.bytes().all(|b| b.is_ascii_digit())
        && (index == "0" || !index.starts_with('0'));
    canonical
        .then(|| index.parse().ok())
        .flatten()
        .map(|i| (name, i, rest))
}

impl StageTable {
    /// Every plugin library the table names: its own and its steps' (`steps.N.library`).
    pub fn libraries(&self) -> impl Iterator<Item = &Setting> {
        self.library.iter().chain(
            self.params
                .iter()
                .filter(|(k, _)| split_step_key(k).is_some_and(|(_, _, key)| key == "library"))
                .map(|(_, s)| s),
        )
    }
}

/// One file, without following `extends`.
struct FileDoc {
    extends: Option<(String, Origin)>,
    name: Option<String>,
    description: Option<String>,
    stages: BTreeMap<StageKind, StageTable>,
    loop_closure: Option<StageTable>,
}

fn valid_top_level_keys() -> String {
    let mut keys: Vec<&str> = TOP_LEVEL_KEYS.to_vec();
    keys.extend(StageKind::ALL.iter().map(|k| k.table()));
    keys.push(crate::loop_closure::LOOP_CLOSURE);
    keys.join(", ")
}

fn parse_file(path: &Path, text: &str) -> Result<FileDoc, LocatedError> {
    let src = Source { path, text };
    let doc = DeTable::parse(text).map_err(|e| LocatedError {
        origin: src.origin(e.span().unwrap_or(0..0)),
        message: e.message().trim().replace('\n', " "),
    })?;
    let mut out = FileDoc {
        extends: None,
        name: None,
        description: None,
        stages: BTreeMap::new(),
        loop_closure: None,
    };
    for (key, value) in doc.get_ref() {
        let k = key.get_ref().as_ref();
        let string_value = |what: &str| -> Result<String, LocatedError> {
            value.get_ref().as_str().map(str::to_owned).ok_or_else(|| {
                src.error(
                    value.span(),
                    format!(
                        "`{what}` must be a string, found {}",
                        value.get_ref().type_str()
                    ),
                )
            })
        };
        match k {
            "extends" => out.extends = Some((string_value("extends")?, src.origin(value.span()))),
            "name" => out.name = Some(string_value("name")?),
            "description" => out.description = Some(string_value("description")?),
            crate::loop_closure::LOOP_CLOSURE => {
                let table = parse_table(&src, path, k, key.span(), value)?;
                if let Some(s) = table.plugin.as_ref().or(table.library.as_ref()) {
                    return Err(LocatedError {
                        origin: s.origin.clone(),
                        message: format!(
                            "[{k}] has no plugin of its own: its matchers are its steps, one [[{k}.steps]] table each with `plugin = \"…\"`"
                        ),
                    });
                }
                out.loop_closure = Some(table);
            }
            _ => {
                let Some(kind) = StageKind::from_table(k) else {
                    return Err(src.error(
                        key.span(),
                        format!(
                            "unknown key `{k}`; valid top-level keys: {}",
                            valid_top_level_keys()
                        ),
                    ));
                };
                out.stages
                    .insert(kind, parse_table(&src, path, k, key.span(), value)?);
            }
        }
    }
    Ok(out)
}

/// One stage table (or `[loop_closure]`): `plugin`, `library`, parameters at their keys, and
/// arrays of tables (`[[k.steps]]`) as `steps.N.KEY` settings.
fn parse_table(
    src: &Source<'_>,
    path: &Path,
    k: &str,
    key_span: std::ops::Range<usize>,
    value: &Spanned<DeValue<'_>>,
) -> Result<StageTable, LocatedError> {
    let DeValue::Table(table) = value.get_ref() else {
        return Err(src.error(value.span(), format!("`{k}` must be a table ([{k}])")));
    };
    let mut stage = StageTable {
        origin: src.origin(key_span),
        plugin: None,
        library: None,
        params: BTreeMap::new(),
    };
    for (pk, pv) in table {
        let name = pk.get_ref().as_ref();
        if let Some(steps) = array_of_tables(pv) {
            // `[[scan_matcher.steps]]`: one setting per key of each table, named
            // `steps.N.KEY` as `--set` addresses it, at the key's own position.
            for (i, step) in steps.iter().enumerate() {
                for (sk, sv) in *step {
                    let key = sk.get_ref().as_ref();
                    let mut value = to_value(src, sv)?;
                    if key == "library"
                        && let toml::Value::String(rel) = &value
                    {
                        value = toml::Value::String(relative_to(path, rel));
                    }
                    // As in a stage table: a plugin or library at its value, a
                    // parameter at its key.
                    let span = match key {
                        "plugin" | "library" => sv.span(),
                        _ => sk.span(),
                    };
                    stage.params.insert(
                        format!("{name}.{i}.{key}"),
                        Setting {
                            value,
                            origin: src.origin(span),
                        },
                    );
                }
            }
            continue;
        }
        let setting = Setting {
            value: to_value(src, pv)?,
            origin: src.origin(pv.span()),
        };
        match name {
            "plugin" | "library" => {
                if !setting.value.is_str() {
                    return Err(src.error(pv.span(), format!("`{name}` must be a string")));
                }
                if name == "plugin" {
                    stage.plugin = Some(setting);
                } else {
                    // Library paths are relative to the file that names them.
                    let rel = setting.value.as_str().unwrap_or_default();
                    stage.library = Some(Setting {
                        value: toml::Value::String(relative_to(path, rel)),
                        origin: setting.origin,
                    });
                }
            }
            _ => {
                // Parameter keys keep the position of the key, which is where a typo is.
                let setting = Setting {
                    origin: src.origin(pk.span()),
                    ..setting
                };
                stage.params.insert(name.to_owned(), setting);
            }
        }
    }
    Ok(stage)
}

/// The `[loop_closure]` table of `text` (read as the file at `path`), for a table built into
/// the program ([`crate::loop_closure::DEFAULT_LOOP_CLOSURE`]).
pub(crate) fn parse_loop_closure(path: &Path, text: &str) -> Result<StageTable, LocatedError> {
    let file = parse_file(path, text)?;
    file.loop_closure.ok_or_else(|| LocatedError {
        origin: Origin::File {
            path: path.to_path_buf(),
            line: 1,
            column: 1,
        },
        message: "no [loop_closure] table".into(),
    })
}

/// Why a pipeline could not be read.
#[derive(Clone, Debug, PartialEq)]
pub enum ReadError {
    Io { path: PathBuf, message: String },
    Located(LocatedError),
}

impl fmt::Display for ReadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReadError::Io { path, message } => write!(f, "{}: {message}", path.display()),
            ReadError::Located(e) => e.fmt(f),
        }
    }
}

impl From<LocatedError> for ReadError {
    fn from(e: LocatedError) -> Self {
        ReadError::Located(e)
    }
}

impl PipelineDoc {
    /// Reads a pipeline file and everything it extends.
    pub fn load(path: &Path) -> Result<PipelineDoc, ReadError> {
        let mut chain: Vec<PathBuf> = Vec::new();
        Self::load_chain(path, &mut chain, None)
    }

    /// Reads a pipeline from `text` as if it were the file at `path` (messages name `path`, an
    /// `extends` is read from disk relative to it): for pipelines built into a program, such
    /// as the conformance kit's reference pipeline.
    pub fn from_text(path: &Path, text: &str) -> Result<PipelineDoc, ReadError> {
        let mut chain: Vec<PathBuf> = Vec::new();
        Self::chain_from_text(path, text, &mut chain, None)
    }

    fn load_chain(
        path: &Path,
        chain: &mut Vec<PathBuf>,
        named_at: Option<Origin>,
    ) -> Result<PipelineDoc, ReadError> {
        let text = std::fs::read_to_string(path).map_err(|e| match &named_at {
            Some(origin) => ReadError::Located(LocatedError {
                origin: origin.clone(),
                message: format!("cannot read extended pipeline {}: {e}", path.display()),
            }),
            None => ReadError::Io {
                path: path.to_path_buf(),
                message: e.to_string(),
            },
        })?;
        Self::chain_from_text(path, &text, chain, named_at)
    }

    fn chain_from_text(
        path: &Path,
        text: &str,
        chain: &mut Vec<PathBuf>,
        named_at: Option<Origin>,
    ) -> Result<PipelineDoc, ReadError> {
        let canonical = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
        if chain.contains(&canonical) {
            return Err(ReadError::Located(LocatedError {
                origin: named_at.unwrap_or(Origin::File {
                    path: path.to_path_buf(),
                    line: 1,
                    column: 1,
                }),
                message: format!("`extends` forms a cycle through {}", path.display()),
            }));
        }
        chain.push(canonical);
        let file = parse_file(path, text)?;
        let mut doc = match &file.extends {
            Some((parent, origin)) => {
                let parent_path = path.parent().unwrap_or(Path::new(".")).join(parent);
                let mut parent_doc = Self::load_chain(&parent_path, chain, Some(origin.clone()))?;
                parent_doc.files.insert(0, path.to_path_buf());
                parent_doc
            }
            None => PipelineDoc {
                files: vec![path.to_path_buf()],
                name: None,
                description: None,
                stages: BTreeMap::new(),
                loop_closure: None,
                dropped: Vec::new(),
            },
        };
        if file.name.is_some() {
            doc.name = file.name;
        }
        if file.description.is_some() {
            doc.description = file.description;
        }
        for (kind, table) in file.stages {
            doc.merge_stage(kind, table);
        }
        if let Some(table) = file.loop_closure {
            doc.merge_loop_closure(table);
        }
        Ok(doc)
    }

    /// Later wins, key by key. A table that switches to another plugin drops the parameters
    /// set for the previous one (they belong to a different parameter list), but keeps the
    /// host's keys of the table ([`crate::host_keys`]); what it dropped is recorded in
    /// [`PipelineDoc::dropped`].
    ///
    /// An array of tables (a chain's `[[scan_matcher.steps]]`) written in a file replaces the
    /// one of the file it extends as a whole; `--set stage.steps.N.key=value` changes one key
    /// of one step, and `--set stage.steps.N.plugin=…` that switches the step's plugin drops
    /// the step's other keys, as a table's plugin switch does.
    fn merge_stage(&mut self, kind: StageKind, table: StageTable) {
        match self.stages.get_mut(&kind) {
            None => {
                self.stages.insert(kind, table);
            }
            Some(existing) => {
                replace_steps(existing, &table);
                let switch = match (&existing.plugin, &table.plugin) {
                    (Some(a), Some(b)) if a.value != b.value => Some((a.clone(), b.clone())),
                    _ => None,
                };
                if let Some((from, to)) = switch {
                    // The host's own keys (e.g. [optimizer] certify) do not depend on the plugin.
                    let host = crate::resolve::host_keys(kind);
                    let (kept, dropped): (BTreeMap<_, _>, BTreeMap<_, _>) =
                        std::mem::take(&mut existing.params)
                            .into_iter()
                            .partition(|(k, _)| host.iter().any(|spec| &spec.name == k));
                    existing.params = kept;
                    existing.library = None;
                    if !dropped.is_empty() {
                        let name = |s: &Setting| s.value.as_str().unwrap_or_default().to_owned();
                        self.dropped.push(DroppedParams {
                            kind,
                            from: name(&from),
                            to: name(&to),
                            origin: to.origin,
                            params: dropped,
                        });
                    }
                }
                existing.origin = table.origin;
                if table.plugin.is_some() {
                    existing.plugin = table.plugin;
                }
                if table.library.is_some() {
                    existing.library = table.library;
                }
                existing.params.extend(table.params);
            }
        }
    }

    /// `[loop_closure]` as [`PipelineDoc::merge_stage`] merges a stage table: later wins key
    /// by key, steps written in a file replace the steps of the file it extends.
    fn merge_loop_closure(&mut self, table: StageTable) {
        match &mut self.loop_closure {
            None => self.loop_closure = Some(table),
            Some(existing) => {
                replace_steps(existing, &table);
                existing.origin = table.origin;
                existing.params.extend(table.params);
            }
        }
    }

    /// What the pipeline computes, as text: every stage's plugin, library and parameters after
    /// `extends` and overrides are merged, in a fixed order, without comments, layout or the
    /// places values were written. Two documents that set the same values give the same text,
    /// so a run can be recognised by it (sweeps hash it into run ids).
    pub fn settings_text(&self) -> String {
        let mut out = String::new();
        for (kind, table) in &self.stages {
            out.push_str(&format!("[{}]\n", kind.table()));
            if let Some(p) = &table.plugin {
                out.push_str(&format!("plugin = {}\n", p.value));
            }
            if let Some(l) = &table.library {
                out.push_str(&format!("library = {}\n", l.value));
            }
            for (key, setting) in &table.params {
                out.push_str(&format!("{key} = {}\n", setting.value));
            }
        }
        if let Some(table) = &self.loop_closure {
            out.push_str(&format!("[{}]\n", crate::loop_closure::LOOP_CLOSURE));
            for (key, setting) in &table.params {
                out.push_str(&format!("{key} = {}\n", setting.value));
            }
        }
        out
    }

    /// Applies `stage.key=value` (value in TOML syntax; a bare word is taken as a string).
    pub fn apply_override(&mut self, arg: &str) -> Result<(), String> {
        let (path, raw) = arg
            .split_once('=')
            .ok_or_else(|| format!("--set {arg}: expected stage.key=value"))?;
        let (stage, key) = path
            .trim()
            .split_once('.')
            .ok_or_else(|| format!("--set {arg}: expected stage.key=value"))?;
        let loop_closure = stage == crate::loop_closure::LOOP_CLOSURE;
        let kind = StageKind::from_table(stage);
        if kind.is_none() && !loop_closure {
            let mut stages: Vec<&str> = StageKind::ALL.iter().map(|k| k.table()).collect();
            stages.push(crate::loop_closure::LOOP_CLOSURE);
            return Err(format!(
                "--set {arg}: unknown stage `{stage}`; stages: {}",
                stages.join(", ")
            ));
        }
        let raw = raw.trim();
        if raw.chars().any(char::is_control) {
            // `k=1\n[x]` would otherwise add a table of its own to the pipeline.
            return Err(format!(
                "--set {arg:?}: the value holds a line break or control character; a value is one TOML value on one line"
            ));
        }
        let value = match format!("v = {raw}").parse::<toml::Table>() {
            Ok(mut t) if t.len() == 1 => {
                t.remove("v").unwrap_or(toml::Value::String(raw.to_owned()))
            }
            Ok(_) => {
                return Err(format!(
                    "--set {arg}: the value is more than one TOML value"
                ));
            }
            // A number TOML cannot hold is an error, not a string.
            Err(_) if raw.parse::<f64>().is_ok() => {
                return Err(format!(
                    "--set {arg}: {raw} is not a number a parameter can hold (finite, at most ±1.8e308)"
                ));
            }
            // A bare word (`variant=tinyslam`, a path) is a string; anything else must be TOML.
            Err(_)
                if !raw
                    .chars()
                    .any(|c| c.is_whitespace() || "=[]{}\"'#".contains(c)) =>
            {
                toml::Value::String(raw.to_owned())
            }
            Err(e) => {
                let why = e.message().to_owned();
                return Err(format!(
                    "--set {arg}: `{raw}` is neither a TOML value nor a bare word ({why}); quote a string: '\"…\"'"
                ));
            }
        };
        let origin = Origin::CommandLine(arg.to_owned());
        let setting = Setting {
            value,
            origin: origin.clone(),
        };
        let table = StageTable {
            origin,
            plugin: None,
            library: None,
            params: BTreeMap::new(),
        };
        let mut table = table;
        match (key.trim(), kind) {
            ("plugin" | "library", None) => {
                return Err(format!(
                    "--set {arg}: [loop_closure] has no plugin of its own: set a step's (loop_closure.steps.N.plugin=…)"
                ));
            }
            ("plugin", _) => table.plugin = Some(setting),
            ("library", _) => table.library = Some(setting),
            (k, _) => {
                table.params.insert(k.to_owned(), setting);
            }
        }
        match kind {
            Some(kind) => self.merge_stage(kind, table),
            None => self.merge_loop_closure(table),
        }
        Ok(())
    }
}

/// Drops from `existing` the steps that `table` replaces: all of an array that a file writes
/// (a file's `[[k.steps]]` replace those of the file it extends), or one step whose plugin
/// `--set` switches (its keys belonged to the old plugin).
fn replace_steps(existing: &mut StageTable, table: &StageTable) {
    let mut replaced: Vec<String> = Vec::new();
    for (key, setting) in &table.params {
        let Some((name, index, rest)) = split_step_key(key) else {
            continue;
        };
        if matches!(setting.origin, Origin::File { .. }) {
            replaced.push(format!("{name}."));
        } else if rest == "plugin"
            && existing.params.get(key).map(|s| &s.value) != Some(&setting.value)
        {
            replaced.push(format!("{name}.{index}."));
        }
    }
    existing
        .params
        .retain(|k, _| !replaced.iter().any(|prefix| k.starts_with(prefix)));
}

/// Whether a `library` value names a file (it has a `/` or an extension: `../lib/x.so`,
/// `libx.so`) rather than a library to look up by name on the plugin search path (`x`).
pub fn names_a_file(library: &str) -> bool {
    library.contains('/') || Path::new(library).extension().is_some()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn unknown_top_level_key_names_line_and_column_and_valid_keys() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "a.toml", "name = \"x\"\n\n  trackr = 3\n");
        let e = PipelineDoc::load(&p).unwrap_err().to_string();
        assert!(e.contains("a.toml:3:3: unknown key `trackr`"), "{e}");
        assert!(e.contains("scan_matcher"), "{e}");
    }

    #[test]
    fn syntax_error_has_location() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(
            dir.path(),
            "b.toml",
            "[tracker]\nplugin = \"odometry\"\nmin_travel = = 1\n",
        );
        let e = PipelineDoc::load(&p).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}:3:", p.display())), "{e}");
    }

    #[test]
    fn library_files_are_found_beside_the_pipeline_that_names_them() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        for (library, expected) in [
            ("libex.so", Some("sub/libex.so")),
            ("../lib/libex.so", Some("sub/../lib/libex.so")),
            ("slam_matcher_example", None),
        ] {
            let p = write(
                &dir.path().join("sub"),
                "p.toml",
                &format!("[scan_matcher]\nplugin = \"x\"\nlibrary = \"{library}\"\n"),
            );
            let doc = PipelineDoc::load(&p).unwrap();
            let got = doc.stages[&StageKind::ScanMatcher]
                .library
                .as_ref()
                .unwrap()
                .value
                .as_str()
                .unwrap()
                .to_owned();
            match expected {
                Some(e) => assert_eq!(Path::new(&got), dir.path().join(e), "{library}"),
                None => assert_eq!(got, library, "a name is looked up on the search path"),
            }
        }
    }

    #[test]
    fn extends_is_later_wins_and_plugin_switch_drops_old_params() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "base.toml",
            "name = \"base\"\n[scan_matcher]\nplugin = \"a\"\nsigma = 0.1\nsteps = 3\n[tracker]\nplugin = \"t\"\nx = 1\n",
        );
        let child = write(
            dir.path(),
            "child.toml",
            "extends = \"base.toml\"\n[scan_matcher]\nsigma = 0.2\n[tracker]\nplugin = \"u\"\n",
        );
        let doc = PipelineDoc::load(&child).unwrap();
        assert_eq!(doc.name.as_deref(), Some("base"));
        let m = &doc.stages[&StageKind::ScanMatcher];
        assert_eq!(m.params["sigma"].value, toml::Value::Float(0.2));
        assert_eq!(m.params["steps"].value, toml::Value::Integer(3));
        match &m.params["sigma"].origin {
            Origin::File { path, line, .. } => assert!(path.ends_with("child.toml") && *line == 3),
            o => panic!("{o:?}"),
        }
        let t = &doc.stages[&StageKind::Tracker];
        assert_eq!(t.plugin.as_ref().unwrap().value.as_str(), Some("u"));
        assert!(t.params.is_empty());
        assert_eq!(doc.files.len(), 2);
        // What the switch dropped is kept, with where the switch was written.
        assert_eq!(doc.dropped.len(), 1);
        let d = &doc.dropped[0];
        assert_eq!(
            (d.kind, d.from.as_str(), d.to.as_str()),
            (StageKind::Tracker, "t", "u")
        );
        assert_eq!(d.params.keys().collect::<Vec<_>>(), ["x"]);
        assert!(
            d.origin.to_string().ends_with("child.toml:5:10"),
            "{}",
            d.origin
        );
    }

    #[test]
    fn settings_text_is_what_the_merged_pipeline_sets_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let base = "[tracker]\nplugin = \"t\"\nmin_travel = 0.2\n[scan_matcher]\nplugin = \"m\"\n";
        write(dir.path(), "base.toml", base);
        let child = write(
            dir.path(),
            "child.toml",
            "extends = \"base.toml\"\n[tracker]\nmin_travel = 0.0\n",
        );
        let text = PipelineDoc::load(&child).unwrap().settings_text();
        assert_eq!(
            text,
            "[tracker]\nplugin = \"t\"\nmin_travel = 0.0\n[scan_matcher]\nplugin = \"m\"\n"
        );
        // Comments, layout and the order of keys do not enter it; values and parents do.
        let relaid = write(
            dir.path(),
            "relaid.toml",
            "# a comment\n[scan_matcher]\nplugin = \"m\"\n\n[tracker]\nmin_travel = 0.0\nplugin = \"t\"\n",
        );
        assert_eq!(PipelineDoc::load(&relaid).unwrap().settings_text(), text);
        write(dir.path(), "base.toml", &base.replace("\"m\"", "\"n\""));
        assert_ne!(PipelineDoc::load(&child).unwrap().settings_text(), text);
        let mut doc = PipelineDoc::load(&child).unwrap();
        let before = doc.settings_text();
        doc.apply_override("tracker.min_travel=0.1").unwrap();
        assert_ne!(doc.settings_text(), before);
    }

    #[test]
    fn plugin_switch_keeps_the_optimizer_host_keys() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "base.toml",
            "[optimizer]\nplugin = \"a\"\ncertify = true\nsteps = 3\n",
        );
        let child = write(
            dir.path(),
            "child.toml",
            "extends = \"base.toml\"\n[optimizer]\nplugin = \"b\"\n",
        );
        let doc = PipelineDoc::load(&child).unwrap();
        let o = &doc.stages[&StageKind::Optimizer];
        assert_eq!(o.params.keys().collect::<Vec<_>>(), ["certify"]);
    }

    #[test]
    fn extends_cycle_and_missing_parent_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "x.toml", "extends = \"y.toml\"\n");
        write(dir.path(), "y.toml", "extends = \"x.toml\"\n");
        let e = PipelineDoc::load(&dir.path().join("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cycle"), "{e}");
        let p = write(dir.path(), "z.toml", "\nextends = \"nope.toml\"\n");
        let e = PipelineDoc::load(&p).unwrap_err().to_string();
        assert!(e.contains("z.toml:2:11") && e.contains("nope.toml"), "{e}");
    }

    #[test]
    fn overrides_parse_toml_values_and_bare_words() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(
            dir.path(),
            "c.toml",
            "[scan_matcher]\nplugin = \"a\"\nsigma = 0.1\n",
        );
        let mut doc = PipelineDoc::load(&p).unwrap();
        doc.apply_override("scan_matcher.sigma=0.5").unwrap();
        doc.apply_override("scan_matcher.mode=fast").unwrap();
        doc.apply_override("scan_matcher.flag=true").unwrap();
        let m = &doc.stages[&StageKind::ScanMatcher];
        assert_eq!(m.params["sigma"].value, toml::Value::Float(0.5));
        assert_eq!(m.params["mode"].value, toml::Value::String("fast".into()));
        assert_eq!(m.params["flag"].value, toml::Value::Boolean(true));
        assert!(
            doc.apply_override("scan_matchr.sigma=1")
                .unwrap_err()
                .contains("unknown stage")
        );
        assert!(doc.apply_override("sigma").is_err());
        // Not a string when it is not one: a number TOML cannot hold, a second line.
        let e = doc.apply_override("scan_matcher.sigma=1e999").unwrap_err();
        assert!(
            e.contains("1e999 is not a number a parameter can hold"),
            "{e}"
        );
        let e = doc.apply_override("scan_matcher.sigma=1\n[x]").unwrap_err();
        assert!(e.contains("line break"), "{e}");
        let e = doc
            .apply_override("scan_matcher.sigma=1 k = 2")
            .unwrap_err();
        assert!(e.contains("neither a TOML value nor a bare word"), "{e}");
        assert_eq!(
            doc.stages[&StageKind::ScanMatcher].params["sigma"].value,
            toml::Value::Float(0.5)
        );
    }
}
