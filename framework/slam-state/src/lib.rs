/*!
Saved states: the file `slam run --save-state FILE` writes and `slam run --continue FILE`
reads (docs/saved-state.md).

A file is a fixed 24-byte prefix followed by a body:

| bytes | field |
|---|---|
| 0..8 | magic `SLAMSTAT` |
| 8..12 | format version, u32 little endian ([`FORMAT_VERSION`]) |
| 12..20 | body length in bytes, u64 little endian (must be the file's length − 24) |
| 20..24 | CRC-32 (IEEE) of the body, u32 little endian |
| 24.. | body: [`SavedState`] in postcard |

The prefix never changes layout, so a file of any version is told apart before its body is
decoded; a file of another version is refused. The body holds a header (pipeline hash and
text, the map store plugin's name and version), what any reader needs without knowing the
store (the output grid and the best hypothesis' trajectory, e.g. to localize in the map), and
the store's own bytes ([`slam_core::stages::MapStore::save_state`]), which only the store
reads back.
*/

use std::path::Path;

use serde::{Deserialize, Serialize};
use slam_core::grid::{GridState, TiledGrid};
use slam_core::stages::TrajectoryPoint;

/// The first eight bytes of every saved state.
pub const MAGIC: [u8; 8] = *b"SLAMSTAT";

/// The format this build writes and reads. Raised whenever the body's layout changes;
/// files of other versions are refused with a message naming both versions.
pub const FORMAT_VERSION: u32 = 1;

/// Bytes before the body.
pub const PREFIX_LEN: usize = 24;

/// What made the state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateHeader {
    /// FNV-1a 64 of `pipeline`, 16 hex digits ([`pipeline_hash`]).
    pub pipeline_hash: String,
    pub pipeline_name: String,
    /// The resolved pipeline's settings (`PipelineDoc::settings_text`).
    pub pipeline: String,
    /// The map store plugin: its name decides the family a state can be continued by.
    pub store: String,
    pub store_version: String,
    /// The cell model plugin: a store's grids hold that model's layers.
    pub cell_model: String,
    /// The `slam` build that wrote the file.
    pub written_by: String,
}

/// A saved state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedState {
    pub header: StateHeader,
    /// The best hypothesis' map as one grid (`MapStore::output_grid`): what `map.pgm` shows.
    pub output_grid: GridState,
    /// The best hypothesis' trajectory of the run that saved (one pose per processed scan).
    pub trajectory: Vec<TrajectoryPoint>,
    /// The map store's content, in the store's own format.
    pub store: Vec<u8>,
}

/// FNV-1a 64 of the pipeline's settings text, as 16 hex digits.
pub fn pipeline_hash(settings: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in settings.as_bytes() {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

impl SavedState {
    /// The file's bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let body =
            postcard::to_stdvec(self).map_err(|e| format!("cannot encode the state: {e}"))?;
        let mut out = Vec::with_capacity(PREFIX_LEN + body.len());
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
        out.extend_from_slice(&body);
        Ok(out)
    }

    /// Reads a file's bytes; `name` (the path) starts every error.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<SavedState, String> {
        if bytes.len() < PREFIX_LEN {
            if bytes.len() >= 8 && bytes[..8] != MAGIC {
                return Err(format!("{name}: not a saved state (no SLAMSTAT magic)"));
            }
            return Err(format!(
                "{name}: truncated saved state: {} bytes, the header alone takes {PREFIX_LEN}",
                bytes.len()
            ));
        }
        if bytes[..8] != MAGIC {
            return Err(format!("{name}: not a saved state (no SLAMSTAT magic)"));
        }
        let word = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4"));
        let version = word(8);
        if version != FORMAT_VERSION {
            return Err(format!(
                "{name}: saved state of format version {version}; this build reads version {FORMAT_VERSION} only (save it again with the slam that reads it)"
            ));
        }
        let declared = u64::from_le_bytes(bytes[12..20].try_into().expect("8"));
        let present = (bytes.len() - PREFIX_LEN) as u64;
        if declared != present {
            return Err(if declared > present {
                format!(
                    "{name}: truncated saved state: the header declares {declared} bytes of body, the file holds {present}"
                )
            } else {
                format!(
                    "{name}: corrupt saved state: {} bytes after the {declared} the header declares",
                    present - declared
                )
            });
        }
        let body = &bytes[PREFIX_LEN..];
        let crc = crc32fast::hash(body);
        if crc != word(20) {
            return Err(format!(
                "{name}: corrupt saved state: checksum {crc:08x} of the body differs from the {:08x} recorded",
                word(20)
            ));
        }
        // postcard reads lengths against the input it has: a corrupt length fails, it does
        // not allocate beyond what the body could hold.
        let (state, rest): (SavedState, _) = postcard::take_from_bytes(body)
            .map_err(|e| format!("{name}: corrupt saved state: {e}"))?;
        if !rest.is_empty() {
            return Err(format!(
                "{name}: corrupt saved state: {} bytes after its end",
                rest.len()
            ));
        }
        Ok(state)
    }

    /// The output grid as a grid (views, rasters).
    pub fn grid(&self) -> Result<TiledGrid, String> {
        TiledGrid::from_state(&self.output_grid).map_err(|e| format!("saved output grid: {e}"))
    }

    /// Refuses to continue this state with a pipeline of another family: another map store
    /// plugin or another cell model (their grids would be read with other layers).
    pub fn check_family(&self, name: &str, store: &str, cell_model: &str) -> Result<(), String> {
        let h = &self.header;
        if h.store != store {
            return Err(format!(
                "{name}: saved by map store `{}` (pipeline `{}`), which map store `{store}` cannot continue",
                h.store, h.pipeline_name
            ));
        }
        if h.cell_model != cell_model {
            return Err(format!(
                "{name}: its maps hold cell model `{}`'s layers; this pipeline's cell model is `{cell_model}`",
                h.cell_model
            ));
        }
        Ok(())
    }
}

/// Reads and checks a saved state (`slam localize --state` reads its grid and trajectory
/// from here).
pub fn read(path: &Path) -> Result<SavedState, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    SavedState::from_bytes(&bytes, &path.display().to_string())
}

/// Writes a saved state.
pub fn write(path: &Path, state: &SavedState) -> Result<(), String> {
    let bytes = state.to_bytes()?;
    std::fs::write(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}

/// A store's content in postcard, behind a tag naming the store's own format and its
/// version, so a store refuses bytes that another store or another version of its format
/// wrote: `(tag, version, content)`.
pub fn encode_store<T: Serialize>(
    tag: &str,
    version: u32,
    content: &T,
) -> slam_core::Result<Vec<u8>> {
    postcard::to_stdvec(&(tag, version, content))
        .map_err(|e| slam_core::SlamError::new(format!("cannot encode the {tag} state: {e}")))
}

/// Reads what [`encode_store`] wrote with the same `tag` and `version`.
pub fn decode_store<T: serde::de::DeserializeOwned>(
    tag: &str,
    version: u32,
    bytes: &[u8],
) -> slam_core::Result<T> {
    let err = |m: String| Err(slam_core::SlamError::new(m));
    let (found, rest): (String, _) = match postcard::take_from_bytes(bytes) {
        Ok(v) => v,
        Err(e) => return err(format!("the saved store state is corrupt: {e}")),
    };
    if found != tag {
        return err(format!(
            "the saved store state is a `{found}` state, not a `{tag}` one"
        ));
    }
    let (v, rest): (u32, _) = postcard::take_from_bytes(rest)
        .map_err(|e| slam_core::SlamError::new(format!("the saved {tag} state is corrupt: {e}")))?;
    if v != version {
        return err(format!(
            "the saved {tag} state has store format version {v}; this store reads version {version}"
        ));
    }
    let (content, rest): (T, _) = postcard::take_from_bytes(rest)
        .map_err(|e| slam_core::SlamError::new(format!("the saved {tag} state is corrupt: {e}")))?;
    if !rest.is_empty() {
        return err(format!(
            "the saved {tag} state is corrupt: {} bytes after its end",
            rest.len()
        ));
    }
    Ok(content)
}

#[cfg(test)]
mod tests;
