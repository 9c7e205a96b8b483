//! An experiment's loops on a cluster: [`LoopParts`], what an executor runs, and
//! [`ClusterLoops`], what the submitting run hands an experiment's loops to.
//!
//! The loops' features and labels ([`LoopData`]) go once into a file in the run directory, not
//! into every task's plan: a plan is sent with each task, and a pool of 100,000 candidates would
//! make each one megabytes. Executors read the file at the run's path (the storage requirement
//! of every cluster run) and keep the last one they read, so a run's loops read it once per
//! executor.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use super::exec::Parts;
use super::options::ClusterLoops;
use crate::stages::{KindConfig, LoopData, Operator, RemoteLoops};

/// What every loop of one experiment shares.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LoopsOf {
    /// The experiment's id, for messages.
    pub node: String,
    /// Its kind.
    pub kind: String,
    /// Its config fields, as [`KindConfig::parse`] reads them.
    pub fields: serde_json::Value,
    /// The loops' data, [`LoopData`] as CBOR, at an absolute path in the run directory.
    pub data_file: PathBuf,
    /// The file's blake3, so an executor never learns from a stale one.
    pub data_hash: String,
}

/// Some loops of one experiment, by index in the experiment's order of loops.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LoopParts {
    /// The experiment.
    pub of: LoopsOf,
    /// The loops' indices.
    pub loops: Vec<u64>,
}

impl Parts for LoopParts {
    const NAME: &'static str = "LoopsExec";

    fn count(&self) -> usize {
        self.loops.len()
    }

    fn run(&self, i: usize) -> Result<(u64, Vec<u8>), String> {
        let index = self.loops[i];
        let of = &self.of;
        let place = |e: String| format!("experiment `{}`, loop {}: {e}", of.node, index + 1);
        let data = load(of).map_err(place)?;
        let config = KindConfig::parse(&of.kind, of.fields.clone()).map_err(place)?;
        let Operator::Table(op) = config.operator().map_err(place)? else {
            return Err(place(format!("`{}` is not an experiment", of.kind)));
        };
        let result = op.run_loop(&data, index as usize).map_err(place)?;
        Ok((index, result))
    }
}

/// The data file this executor read last, by hash.
static LAST: Mutex<Option<(String, Arc<LoopData>)>> = Mutex::new(None);

/// The loops' data: the file `of` names, read and checked once per executor.
fn load(of: &LoopsOf) -> Result<Arc<LoopData>, String> {
    let mut last = LAST.lock().unwrap_or_else(|p| p.into_inner());
    if let Some((hash, data)) = last.as_ref()
        && *hash == of.data_hash
    {
        return Ok(data.clone());
    }
    let file = of.data_file.display();
    let bytes = std::fs::read(&of.data_file).map_err(|e| {
        format!(
            "cannot read the loops' data {file}: {e} (executors need the run directory at the \
             run's path: one machine, or shared storage at the same path)"
        )
    })?;
    if blake3::hash(&bytes).to_hex().as_str() != of.data_hash {
        return Err(format!(
            "{file} is not the data this run wrote (its content changed): run again"
        ));
    }
    let data: LoopData = ciborium::from_reader(bytes.as_slice())
        .map_err(|e| format!("{file} is not a reachflow loops file: {e}"))?;
    let data = Arc::new(data);
    *last = Some((of.data_hash.clone(), data.clone()));
    Ok(data)
}

impl RemoteLoops for ClusterLoops {
    fn run(
        &self,
        data: &LoopData,
        count: usize,
        tick: &(dyn Fn() + Sync),
    ) -> Result<Vec<Vec<u8>>, String> {
        let mut bytes = Vec::new();
        ciborium::into_writer(data, &mut bytes).map_err(|e| e.to_string())?;
        let hash = blake3::hash(&bytes).to_hex().to_string();
        let dir = std::path::absolute(self.run_dir.join("_cluster"))
            .map_err(|e| format!("{}: {e}", self.run_dir.display()))?;
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let file = dir.join(format!("{}-{}.cbor", self.node, &hash[..16]));
        let tmp = file.with_extension("cbor.tmp");
        std::fs::write(&tmp, &bytes)
            .and_then(|()| std::fs::rename(&tmp, &file))
            .map_err(|e| format!("{}: {e}", file.display()))?;
        let of = LoopsOf {
            node: self.node.clone(),
            kind: self.kind.clone(),
            fields: self.fields.clone(),
            data_file: file.clone(),
            data_hash: hash,
        };
        let keys: Vec<u64> = (0..count as u64).collect();
        let job = format!("reachflow experiment {}", self.node);
        let results = super::jobs::run_parts(&self.address, &job, &keys, tick, |keys| LoopParts {
            of: of.clone(),
            loops: keys.to_vec(),
        });
        let _ = std::fs::remove_file(&file);
        // Left if another experiment's file is still in it.
        let _ = std::fs::remove_dir(&dir);
        // By key: the loops' order.
        Ok(results?.into_values().collect())
    }
}
