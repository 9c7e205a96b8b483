//! `manifest.json`: what a run wrote, so re-runs can skip unchanged stages and SQL can find
//! tables.
//!
//! Per stage: its kind, the config hash, the input hashes (files' content hashes for sources,
//! upstream stage keys for stages), the combined cache key, each table's row count, layout and
//! schema, timings, the reachflow version and build, and what input was lost. Written atomically
//! after every stage.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;

use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use datafusion::arrow::error::ArrowError;
use serde::{Deserialize, Serialize};

use crate::table::TableDecl;

/// The file name inside a run directory.
pub const FILE_NAME: &str = "manifest.json";

/// Why a manifest, or a table's schema recorded in it, cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// The file exists but cannot be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The manifest file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a manifest reachflow wrote.
    #[error("{}: not a reachflow manifest ({source})", path.display())]
    Parse {
        /// The manifest file.
        path: PathBuf,
        /// What the JSON reader found.
        #[source]
        source: serde_json::Error,
    },
    /// A recorded column type is not one Arrow can read back.
    #[error("column `{column}` has unreadable type `{data_type}`: {source}")]
    ColumnType {
        /// The column.
        column: String,
        /// The type as recorded.
        data_type: String,
        /// Arrow's complaint.
        #[source]
        source: ArrowError,
    },
}

/// The whole manifest.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    /// reachflow version that last wrote it.
    pub reachflow_version: String,
    /// Pipeline name.
    pub pipeline: String,
    /// The pipeline file.
    pub pipeline_file: String,
    /// Per stage id.
    pub stages: BTreeMap<String, StageRecord>,
}

/// One stage's record.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct StageRecord {
    /// The kind.
    pub kind: String,
    /// reachflow version that ran it.
    pub version: String,
    /// The build that ran it ([`crate::BUILD_ID`]; empty in manifests written before builds were
    /// recorded).
    #[serde(default)]
    pub build: String,
    /// blake3 of kind + canonical config.
    pub config_hash: String,
    /// Input name → hash (file content hash, or upstream stage key).
    pub input_hashes: BTreeMap<String, String>,
    /// blake3 of version, build, config hash and input hashes: equal keys mean the same tables.
    pub key: String,
    /// The tables it wrote.
    pub tables: BTreeMap<String, TableRecord>,
    /// Unix time (ms) when it finished.
    pub finished_unix_ms: u64,
    /// Wall time it took, seconds.
    pub seconds: f64,
    /// Input lost to corruption (sources with `on_corrupt: recover`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lost: Option<Lost>,
    /// Per session, for sources and frame stages: the session's own cache key, so that a run
    /// re-processes only the sessions whose key changed (see [`SessionPart`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub sessions: BTreeMap<String, SessionPart>,
}

/// One session of a source or frame stage.
///
/// A source's part keys the session's recording (its content and the source's config) and names
/// its file; a frame stage's part keys what made its `session=<s>` partitions (the stage's config,
/// the build, its inputs' parts for the session) and counts their rows. A frame stage's
/// partitions of a session are written and recorded together, after which the manifest is saved:
/// an interrupted run resumes at the first session not recorded.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct SessionPart {
    /// The session's cache key: equal keys mean the same partitions.
    pub key: String,
    /// The recording (sources only).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub file: String,
    /// Rows of the session's partition, per table (frame stages only).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub rows: BTreeMap<String, u64>,
    /// Frames of the session lost to damage (frame stages, `on_corrupt: recover`): kept on the
    /// first frame stage of a pass that wrote the session, so a run counts them once.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lost: Option<Lost>,
}

/// What was lost reading damaged input.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Lost {
    /// Bytes given up.
    pub bytes: u64,
    /// Chunks given up.
    pub chunks: u64,
    /// Messages that did not decode.
    pub messages: u64,
    /// Frames lost because an image did not decode: its CDR message, when the source indexed
    /// it, or its pixels, when a frame stage decoded it.
    pub frames: u64,
    /// Each damaged place.
    pub places: Vec<LostPlace>,
}

impl Lost {
    /// Add `other` to this.
    pub fn add(&mut self, other: &Lost) {
        self.bytes += other.bytes;
        self.chunks += other.chunks;
        self.messages += other.messages;
        self.frames += other.frames;
        self.places.extend(other.places.iter().cloned());
    }

    /// Whether anything was lost.
    pub fn any(&self) -> bool {
        self.bytes > 0
            || self.chunks > 0
            || self.messages > 0
            || self.frames > 0
            || !self.places.is_empty()
    }
}

/// One damaged place in an input file.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct LostPlace {
    /// The file.
    pub file: String,
    /// Byte offset.
    pub offset: u64,
    /// Bytes of the file given up there (0 where records are counted instead).
    pub bytes: u64,
    /// Records given up there whose bytes were read: one inside a chunk, or a message whose
    /// payload does not decode.
    #[serde(default)]
    pub records: u64,
    /// What was wrong.
    pub what: String,
}

/// One table's record.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct TableRecord {
    /// Folder relative to the run directory.
    pub path: String,
    /// Row count.
    pub rows: u64,
    /// Hive-partitioned by session.
    pub by_session: bool,
    /// Columns.
    pub schema: Vec<ColumnRecord>,
}

/// One column.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ColumnRecord {
    /// Name.
    pub name: String,
    /// Arrow type, as Arrow prints it (`Int64`, `Utf8`, ...).
    #[serde(rename = "type")]
    pub data_type: String,
    /// Nullable.
    pub nullable: bool,
}

impl TableRecord {
    /// The record of a declared table with `rows` rows.
    pub fn of(decl: &TableDecl, rows: u64) -> Self {
        Self {
            path: decl.name.clone(),
            rows,
            by_session: decl.by_session,
            schema: decl
                .schema
                .fields()
                .iter()
                .map(|f| ColumnRecord {
                    name: f.name().clone(),
                    data_type: f.data_type().to_string(),
                    nullable: f.is_nullable(),
                })
                .collect(),
        }
    }

    /// The Arrow schema back from the record.
    pub fn arrow_schema(&self) -> Result<SchemaRef, ManifestError> {
        let fields = self
            .schema
            .iter()
            .map(|c| {
                DataType::from_str(&c.data_type)
                    .map(|t| Field::new(&c.name, t, c.nullable))
                    .map_err(|source| ManifestError::ColumnType {
                        column: c.name.clone(),
                        data_type: c.data_type.clone(),
                        source,
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Arc::new(Schema::new(fields)))
    }
}

impl Manifest {
    /// Read `<run_dir>/manifest.json`; `Ok(None)` when there is none.
    pub fn read(run_dir: &Path) -> Result<Option<Self>, ManifestError> {
        let path = run_dir.join(FILE_NAME);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(ManifestError::Read { path, source }),
        };
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|source| ManifestError::Parse { path, source })
    }

    /// Write atomically (temp file + rename).
    pub fn write(&self, run_dir: &Path) -> Result<PathBuf, std::io::Error> {
        let path = run_dir.join(FILE_NAME);
        let tmp = run_dir.join(format!(".{FILE_NAME}.tmp-{}", std::process::id()));
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(&tmp, text + "\n")?;
        std::fs::rename(&tmp, &path)?;
        Ok(path)
    }

    /// Every table of the run: name → record.
    pub fn tables(&self) -> BTreeMap<&str, &TableRecord> {
        self.stages
            .values()
            .flat_map(|s| s.tables.iter().map(|(n, t)| (n.as_str(), t)))
            .collect()
    }
}

/// Hex blake3 of some bytes.
pub fn hash_bytes(b: &[u8]) -> String {
    blake3::hash(b).to_hex().to_string()
}

/// Hex blake3 of a file's content (memory-mapped, multi-threaded for large files).
pub fn hash_file(path: &Path) -> Result<String, std::io::Error> {
    let mut h = blake3::Hasher::new();
    h.update_mmap_rayon(path)?;
    Ok(h.finalize().to_hex().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manifest_that_is_not_one_or_has_a_bad_type_says_which() {
        let dir = tempfile::tempdir().unwrap();
        assert!(Manifest::read(dir.path()).unwrap().is_none());
        std::fs::write(dir.path().join(FILE_NAME), "{").unwrap();
        let e = Manifest::read(dir.path()).unwrap_err();
        assert!(matches!(e, ManifestError::Parse { .. }), "{e:?}");
        let text = e.to_string();
        let want = format!(
            "{}: not a reachflow manifest (",
            dir.path().join(FILE_NAME).display()
        );
        assert!(text.starts_with(&want), "{text}");

        let t = TableRecord {
            schema: vec![ColumnRecord {
                name: "x".into(),
                data_type: "Float65".into(),
                nullable: false,
            }],
            ..Default::default()
        };
        let e = t.arrow_schema().unwrap_err();
        assert!(
            matches!(&e, ManifestError::ColumnType { column, data_type, .. }
                if column == "x" && data_type == "Float65"),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with("column `x` has unreadable type `Float65`: "),
            "{e}"
        );
    }
}
