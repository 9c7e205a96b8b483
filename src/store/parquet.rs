//! Run tables on disk: Parquet with zstd, Hive-partitioned by `session`, written atomically.
//!
//! A [`TableWriter`] writes into a fresh folder under `<run>/.tmp/` and [`TableWriter::finish`]
//! renames it into `<run>/<table>/` in one step, so a reader (or a re-run after a crash) only ever
//! sees complete tables. Session-partitioned tables keep `session` in the path
//! (`session=<s>/part-00000.parquet`), not in the files, as Hive layouts do.
//!
//! A writer made by [`TableWriter::partitions`] replaces one session's partition at a time
//! instead: each `session=<s>/` folder moves into the table when its session is closed, and the
//! table's other partitions stay as they are. Frame stages write that way, so a run re-processes
//! only the sessions whose input changed.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use datafusion::arrow::array::{Array, AsArray, RecordBatch};
use datafusion::arrow::compute::filter_record_batch;
use datafusion::arrow::datatypes::SchemaRef;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use thiserror::Error;

use crate::table::{TableDecl, safe_partition_value};

/// Check a written table's folder against the row count its manifest records: every `.parquet`
/// file under `dir` must have a readable footer, and their rows must add up to `rows`. Only the
/// footers are read. The error names the file and what is wrong with it.
pub fn check_table(dir: &Path, rows: u64) -> Result<(), TableError> {
    fn files(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), TableError> {
        let unreadable = |source| TableError::Unreadable {
            path: dir.to_path_buf(),
            source,
        };
        for e in std::fs::read_dir(dir).map_err(unreadable)? {
            let e = e.map_err(unreadable)?;
            let path = e.path();
            // The entry's own type: a link to a folder is not followed (a loop would recurse).
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                files(&path, out)?;
            } else if path.extension().is_some_and(|x| x == "parquet") {
                out.push(path);
            }
        }
        Ok(())
    }
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let mut list = Vec::new();
    files(dir, &mut list)?;
    let mut found = 0u64;
    for path in list {
        let file = match File::open(&path) {
            Ok(f) => f,
            Err(source) => return Err(TableError::Unreadable { path, source }),
        };
        let reader = match SerializedFileReader::new(file) {
            Ok(r) => r,
            Err(source) => return Err(TableError::NotParquet { path, source }),
        };
        found += reader.metadata().file_metadata().num_rows().max(0) as u64;
    }
    if found != rows {
        return Err(TableError::RowCount {
            dir: dir.to_path_buf(),
            found,
            rows,
        });
    }
    Ok(())
}

/// Why a table could not be written, or does not hold on disk what its manifest records.
#[derive(Debug, Error)]
pub enum TableError {
    /// A filesystem operation failed.
    #[error(
        "cannot write table `{table}` at {}: {source}{}",
        path.display(),
        super::disk::full_disk_hint(&source.to_string())
    )]
    Io {
        /// Table name.
        table: String,
        /// The path involved.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Parquet or Arrow refused the data.
    #[error(
        "cannot write table `{table}`: {what}{}",
        super::disk::full_disk_hint(what)
    )]
    Data {
        /// Table name.
        table: String,
        /// What went wrong.
        what: String,
    },
    /// A written table's folder or one of its files cannot be read.
    #[error("{}: {source}", path.display())]
    Unreadable {
        /// The folder or file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A written table's file has no readable Parquet footer.
    #[error("{}: not a readable Parquet file ({source})", path.display())]
    NotParquet {
        /// The file.
        path: PathBuf,
        /// What the Parquet reader found.
        source: parquet::errors::ParquetError,
    },
    /// A written table's files hold another number of rows than its manifest records.
    #[error("{}: its files hold {found} rows, the run's manifest says {rows}", dir.display())]
    RowCount {
        /// The table's folder.
        dir: PathBuf,
        /// Rows in its files.
        found: u64,
        /// Rows the manifest records.
        rows: u64,
    },
}

fn props() -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).unwrap_or_default()))
        .set_max_row_group_row_count(Some(65_536))
        .build()
}

/// Writes one table, atomically.
pub struct TableWriter {
    decl: TableDecl,
    file_schema: SchemaRef,
    tmp_dir: PathBuf,
    final_dir: PathBuf,
    writers: BTreeMap<String, ArrowWriter<File>>,
    /// Sessions whose file is complete ([`TableWriter::close_session`]).
    closed: std::collections::BTreeSet<String>,
    rows: u64,
    /// Rows written per session.
    session_rows: BTreeMap<String, u64>,
    /// Move each session's partition into the table when it is closed
    /// ([`TableWriter::partitions`]).
    per_session: bool,
    /// Leave closed sessions' partitions in the writer's folder for another process to commit
    /// ([`TableWriter::staged`]).
    staged: bool,
}

impl TableWriter {
    /// Start writing `decl` for the run at `run_dir`.
    pub fn create(run_dir: &Path, decl: &TableDecl) -> Result<Self, TableError> {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let tmp_dir =
            run_dir
                .join(".tmp")
                .join(format!("{}-{}-{stamp}", decl.name, std::process::id()));
        std::fs::create_dir_all(&tmp_dir).map_err(|source| TableError::Io {
            table: decl.name.clone(),
            path: tmp_dir.clone(),
            source,
        })?;
        let file_schema = decl.file_schema();
        Ok(Self {
            final_dir: run_dir.join(&decl.name),
            decl: decl.clone(),
            file_schema,
            tmp_dir,
            writers: BTreeMap::new(),
            closed: Default::default(),
            rows: 0,
            session_rows: BTreeMap::new(),
            per_session: false,
            staged: false,
        })
    }

    /// Start replacing partitions of the session-partitioned table `decl`, one session at a
    /// time: [`TableWriter::close_session`] moves the session's new partition into the table (or
    /// removes its old one when the session has no rows now). Partitions of sessions never
    /// written are kept.
    pub fn partitions(run_dir: &Path, decl: &TableDecl) -> Result<Self, TableError> {
        let mut w = Self::create(run_dir, decl)?;
        if !decl.by_session {
            return Err(w.data_err(
                "only a table partitioned by session can be written a session at a time",
            ));
        }
        w.per_session = true;
        Ok(w)
    }

    /// Start writing sessions' partitions of `decl` that another process moves into the table
    /// ([`TableWriter::commit_staged`]): a cluster's executor writes them, the run that records
    /// them in its manifest commits them. [`TableWriter::into_staged`] closes the files and
    /// keeps them.
    pub fn staged(run_dir: &Path, decl: &TableDecl) -> Result<Self, TableError> {
        let mut w = Self::partitions(run_dir, decl)?;
        w.per_session = false;
        w.staged = true;
        Ok(w)
    }

    /// Close a [`TableWriter::staged`] writer's files and keep them: the folder holding its
    /// `session=<s>/` partitions, for [`TableWriter::commit_staged`].
    pub fn into_staged(mut self) -> Result<PathBuf, TableError> {
        for (_, w) in std::mem::take(&mut self.writers) {
            w.close().map_err(|e| TableError::Data {
                table: self.decl.name.clone(),
                what: e.to_string(),
            })?;
        }
        // Taken, so that drop leaves it.
        Ok(std::mem::take(&mut self.tmp_dir))
    }

    /// Move the partition of `session` that a [`TableWriter::staged`] writer left in `staged`
    /// into the table `decl` of the run at `run_dir`, replacing the one there (a session with no
    /// rows loses its old partition), and remove `staged`.
    pub fn commit_staged(
        run_dir: &Path,
        decl: &TableDecl,
        session: &str,
        staged: &Path,
    ) -> Result<(), TableError> {
        let key = safe_partition_value(session);
        let r = commit_partition(decl, &run_dir.join(&decl.name), staged, &key);
        let _ = std::fs::remove_dir_all(staged);
        r
    }

    /// Remove the partition of `session` from the table `decl` of the run at `run_dir` (a session
    /// whose recording is gone). Nothing happens when it has none.
    pub fn remove_partition(
        run_dir: &Path,
        decl: &TableDecl,
        session: &str,
    ) -> Result<(), TableError> {
        let dir = run_dir
            .join(&decl.name)
            .join(format!("session={}", safe_partition_value(session)));
        match std::fs::remove_dir_all(&dir) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(TableError::Io {
                table: decl.name.clone(),
                path: dir,
                source: e,
            }),
            _ => Ok(()),
        }
    }

    fn data_err(&self, what: impl ToString) -> TableError {
        TableError::Data {
            table: self.decl.name.clone(),
            what: what.to_string(),
        }
    }

    fn writer(&mut self, session: Option<&str>) -> Result<&mut ArrowWriter<File>, TableError> {
        let key = session.map(safe_partition_value).unwrap_or_default();
        if self.closed.contains(&key) {
            return Err(self.data_err(format!(
                "rows for session `{key}` arrived after its file was closed"
            )));
        }
        if !self.writers.contains_key(&key) {
            let dir = match session {
                Some(_) => self.tmp_dir.join(format!("session={key}")),
                None => self.tmp_dir.clone(),
            };
            let path = dir.join("part-00000.parquet");
            let io = |source| TableError::Io {
                table: self.decl.name.clone(),
                path: path.clone(),
                source,
            };
            std::fs::create_dir_all(&dir).map_err(io)?;
            let f = File::create(&path).map_err(io)?;
            let w = ArrowWriter::try_new(f, self.file_schema.clone(), Some(props()))
                .map_err(|e| self.data_err(e))?;
            self.writers.insert(key.clone(), w);
        }
        let table = self.decl.name.clone();
        self.writers.get_mut(&key).ok_or(TableError::Data {
            table,
            what: "writer vanished".into(),
        })
    }

    /// Append a batch with the table's full schema (sessions may be mixed).
    pub fn write(&mut self, batch: &RecordBatch) -> Result<(), TableError> {
        if batch.num_rows() == 0 {
            return Ok(());
        }
        if batch.schema().fields() != self.decl.schema.fields() {
            return Err(self.data_err(format!(
                "batch schema {:?} differs from the declared schema {:?}",
                batch.schema(),
                self.decl.schema
            )));
        }
        if !self.decl.by_session {
            let b = batch.clone();
            self.writer(None)?.write(&b).map_err(|e| TableError::Data {
                table: self.decl.name.clone(),
                what: e.to_string(),
            })?;
            self.rows += batch.num_rows() as u64;
            return Ok(());
        }
        let idx = batch
            .schema()
            .index_of("session")
            .map_err(|e| self.data_err(e))?;
        let sessions = batch.column(idx).as_string::<i32>().clone();
        let mut distinct: Vec<String> = Vec::new();
        for i in 0..sessions.len() {
            let s = sessions.value(i);
            if !distinct.iter().any(|d| d == s) {
                distinct.push(s.to_string());
            }
        }
        for s in distinct {
            if safe_partition_value(&s) != s {
                return Err(self.data_err(format!(
                    "session value `{s}` can't name a partition folder; use letters, digits, `_`, `-` and `.` only"
                )));
            }
            let part = if sessions.len() == 1 || (0..sessions.len()).all(|i| sessions.value(i) == s)
            {
                batch.clone()
            } else {
                let mask: datafusion::arrow::array::BooleanArray = (0..sessions.len())
                    .map(|i| Some(sessions.value(i) == s))
                    .collect();
                filter_record_batch(batch, &mask).map_err(|e| self.data_err(e))?
            };
            let mut cols = part.columns().to_vec();
            cols.remove(idx);
            let file_batch = RecordBatch::try_new(self.file_schema.clone(), cols)
                .map_err(|e| self.data_err(e))?;
            let name = self.decl.name.clone();
            self.writer(Some(&s))?
                .write(&file_batch)
                .map_err(|e| TableError::Data {
                    table: name,
                    what: e.to_string(),
                })?;
            self.rows += file_batch.num_rows() as u64;
            *self.session_rows.entry(s).or_default() += file_batch.num_rows() as u64;
        }
        Ok(())
    }

    /// Close the file of `session` now (its rows are complete): an open file keeps its row
    /// group's encoded pages in memory until it is closed, so a run closes each session's files
    /// when it moves to the next session instead of holding every session's until the end.
    /// Writing rows of that session afterwards is an error. Returns the session's row count.
    ///
    /// A writer made by [`TableWriter::partitions`] also moves the session's partition into the
    /// table now, replacing the one there (two renames: the old partition aside, the new one in).
    pub fn close_session(&mut self, session: &str) -> Result<u64, TableError> {
        let rows = self.close_session_files(session)?;
        self.commit_session(session)?;
        Ok(rows)
    }

    /// The first half of [`TableWriter::close_session`]: close the session's file (the
    /// expensive part: its row groups are encoded and written) and return its row count.
    pub fn close_session_files(&mut self, session: &str) -> Result<u64, TableError> {
        let key = safe_partition_value(session);
        if let Some(w) = self.writers.remove(&key) {
            w.close().map_err(|e| TableError::Data {
                table: self.decl.name.clone(),
                what: e.to_string(),
            })?;
        }
        if self.decl.by_session {
            self.closed.insert(key.clone());
        }
        Ok(self.session_rows.get(&key).copied().unwrap_or(0))
    }

    /// The second half of [`TableWriter::close_session`]: for a writer made by
    /// [`TableWriter::partitions`], move the session's closed partition into the table (two
    /// renames, for a run's commit). Other writers keep it.
    pub fn commit_session(&mut self, session: &str) -> Result<(), TableError> {
        if self.per_session {
            self.commit_partition(&safe_partition_value(session))?;
        }
        Ok(())
    }

    /// Move the written partition of `key` into the table, replacing the one there.
    fn commit_partition(&self, key: &str) -> Result<(), TableError> {
        commit_partition(&self.decl, &self.final_dir, &self.tmp_dir, key)
    }

    /// Close the files and move the table into place, replacing any older version. Returns the
    /// row count.
    pub fn finish(mut self) -> Result<u64, TableError> {
        if self.staged {
            return Err(self.data_err("a staged table is committed by the run, not finished"));
        }
        if self.per_session {
            return self.finish_partitions();
        }
        if !self.decl.by_session && self.writers.is_empty() {
            self.writer(None)?; // an empty table is still a readable file with its schema
        }
        for (_, w) in std::mem::take(&mut self.writers) {
            w.close().map_err(|e| TableError::Data {
                table: self.decl.name.clone(),
                what: e.to_string(),
            })?;
        }
        let io = |path: &Path, source| TableError::Io {
            table: self.decl.name.clone(),
            path: path.to_path_buf(),
            source,
        };
        let mut old = None;
        if self.final_dir.exists() {
            let trash = self.tmp_dir.with_extension("old");
            std::fs::rename(&self.final_dir, &trash).map_err(|e| io(&self.final_dir, e))?;
            old = Some(trash);
        }
        if let Err(e) = std::fs::rename(&self.tmp_dir, &self.final_dir) {
            // Put the previous version back rather than leave no table at all.
            if let Some(trash) = &old {
                let _ = std::fs::rename(trash, &self.final_dir);
            }
            return Err(io(&self.tmp_dir, e));
        }
        if let Some(trash) = old {
            let _ = std::fs::remove_dir_all(trash);
        }
        Ok(self.rows)
    }
}

impl TableWriter {
    /// [`TableWriter::finish`] of a writer made by [`TableWriter::partitions`]: commit the
    /// sessions still open, and make sure the table's folder exists (a table of no rows).
    fn finish_partitions(mut self) -> Result<u64, TableError> {
        let open: Vec<String> = self.writers.keys().cloned().collect();
        for s in open {
            self.close_session(&s)?;
        }
        std::fs::create_dir_all(&self.final_dir).map_err(|source| TableError::Io {
            table: self.decl.name.clone(),
            path: self.final_dir.clone(),
            source,
        })?;
        Ok(self.rows)
    }
}

/// Move the partition of `key` written under `from` into the table folder `table_dir`,
/// replacing the one there (two renames: the old partition aside, the new one in); a session
/// without rows loses its old partition.
fn commit_partition(
    decl: &TableDecl,
    table_dir: &Path,
    from: &Path,
    key: &str,
) -> Result<(), TableError> {
    let part = format!("session={key}");
    let new = from.join(&part);
    let target = table_dir.join(&part);
    let io = |path: &Path, source| TableError::Io {
        table: decl.name.clone(),
        path: path.to_path_buf(),
        source,
    };
    std::fs::create_dir_all(table_dir).map_err(|e| io(table_dir, e))?;
    let trash = from.join(format!("{part}.old"));
    let had_old = match std::fs::rename(&target, &trash) {
        Ok(()) => true,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
        Err(e) => return Err(io(&target, e)),
    };
    if new.exists()
        && let Err(e) = std::fs::rename(&new, &target)
    {
        // Put the previous partition back rather than leave the session without one.
        if had_old {
            let _ = std::fs::rename(&trash, &target);
        }
        return Err(io(&new, e));
    }
    if had_old {
        let _ = std::fs::remove_dir_all(&trash);
    }
    Ok(())
}

impl Drop for TableWriter {
    fn drop(&mut self) {
        // An unfinished table leaves nothing behind.
        if self.tmp_dir.exists() {
            self.writers.clear();
            let _ = std::fs::remove_dir_all(&self.tmp_dir);
        }
    }
}

/// Number of rows in a column that are null (used by tests and summaries).
pub fn null_count(a: &dyn Array) -> usize {
    a.null_count()
}

#[cfg(test)]
mod tests {
    use super::*;
    use datafusion::arrow::array::{StringArray, UInt32Array};
    use datafusion::arrow::datatypes::{DataType, Field};
    use std::sync::Arc;

    fn batch(decl: &TableDecl, session: &str, values: &[u32]) -> RecordBatch {
        RecordBatch::try_new(
            decl.schema.clone(),
            vec![
                Arc::new(UInt32Array::from(values.to_vec())),
                Arc::new(StringArray::from(vec![session; values.len()])),
            ],
        )
        .unwrap()
    }

    #[test]
    fn a_table_is_checked_against_its_row_count_and_footers() {
        let dir = tempfile::tempdir().unwrap();
        let decl = TableDecl::by_session("t", vec![Field::new("v", DataType::UInt32, false)]);
        let mut w = TableWriter::create(dir.path(), &decl).unwrap();
        w.write(&batch(&decl, "a", &[1, 2, 3])).unwrap();
        w.finish().unwrap();
        let table = dir.path().join("t");
        check_table(&table, 3).unwrap();
        let e = check_table(&table, 4).unwrap_err();
        assert!(
            matches!(
                e,
                TableError::RowCount {
                    found: 3,
                    rows: 4,
                    ..
                }
            ),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            format!(
                "{}: its files hold 3 rows, the run's manifest says 4",
                table.display()
            )
        );
        let file = table.join("session=a/part-00000.parquet");
        std::fs::write(&file, b"not parquet").unwrap();
        let e = check_table(&table, 3).unwrap_err();
        assert!(
            matches!(&e, TableError::NotParquet { path, .. } if *path == file),
            "{e:?}"
        );
        let text = e.to_string();
        let want = format!("{}: not a readable Parquet file (", file.display());
        assert!(text.starts_with(&want), "{text}");
        let e = check_table(&dir.path().join("gone"), 0).unwrap_err();
        assert!(matches!(e, TableError::Unreadable { .. }), "{e:?}");
    }

    #[test]
    fn a_closed_session_is_complete_and_takes_no_more_rows() {
        let dir = tempfile::tempdir().unwrap();
        let decl = TableDecl::by_session("t", vec![Field::new("v", DataType::UInt32, false)]);
        let mut w = TableWriter::create(dir.path(), &decl).unwrap();
        w.write(&batch(&decl, "a", &[1, 2, 3])).unwrap();
        w.close_session("a").unwrap();
        // Its file already has its footer: readable before the table is finished.
        let tmp = w.tmp_dir.join("session=a/part-00000.parquet");
        let bytes = std::fs::read(&tmp).unwrap();
        assert_eq!(&bytes[bytes.len() - 4..], b"PAR1");
        w.write(&batch(&decl, "b", &[4])).unwrap();
        let e = w.write(&batch(&decl, "a", &[5])).unwrap_err().to_string();
        assert!(e.contains("after its file was closed"), "{e}");
        assert_eq!(w.finish().unwrap(), 4);
        for s in ["a", "b"] {
            assert!(
                dir.path()
                    .join(format!("t/session={s}/part-00000.parquet"))
                    .is_file()
            );
        }
    }
}
