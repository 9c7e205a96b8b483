//! Sessions as the unit of a frame pass: each frame stage's partitions are keyed per session, so
//! a run processes only the sessions whose key changed.
//!
//! A session's key for a frame stage is the cache key of (the stage's config and declared
//! schemas, the build, each input's key for that session): a source's session key covers the
//! session's recording, a frame stage's the partitions it made of it. A stage's whole key, which
//! table stages downstream see, is the key of its sessions' keys, so any changed, added or removed
//! session re-runs them. Partitions of sessions whose recording is gone are removed.

use std::collections::BTreeMap;

use super::RunError;
use super::context::Ctx;
use super::plan::{combined_key, config_hash, input_keys};
use crate::config::Node;
use crate::store::manifest::{Lost, SessionPart, StageRecord, TableRecord};
use crate::store::parquet::TableWriter;

/// How many sessions a frame stage processed, kept and removed in a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SessionCounts {
    /// Sessions whose partitions were made in this run.
    pub processed: usize,
    /// Sessions whose partitions were kept (their key was unchanged).
    pub kept: usize,
    /// Sessions whose partitions were removed (their recording is gone).
    pub removed: usize,
}

/// What a frame pass has to do, session by session.
pub(super) struct SessionPlan<'p> {
    /// Every session of the source, in order, with the group's members stale for it.
    pub sessions: Vec<(String, Vec<&'p Node>)>,
    /// Per member id: the sessions it holds partitions of that are no longer in the source.
    pub gone: BTreeMap<String, Vec<String>>,
}

impl<'p> SessionPlan<'p> {
    /// Key every member of `group` per session of `root` (into `cx.session_keys`, and its whole
    /// key into `cx.keys`), and find what is stale and what is gone.
    pub(super) fn of(cx: &mut Ctx<'_>, group: &[&'p Node], root: &Node) -> Self {
        let sessions: Vec<String> = cx
            .session_keys
            .get(&root.id)
            .map(|m| m.keys().cloned().collect())
            .unwrap_or_default();
        for n in group {
            let config = config_hash(n);
            let per: BTreeMap<String, String> = sessions
                .iter()
                .map(|s| {
                    let inputs: BTreeMap<String, String> = n
                        .upstream
                        .iter()
                        .map(|u| {
                            let key = cx
                                .session_keys
                                .get(u)
                                .and_then(|m| m.get(s))
                                .or_else(|| cx.keys.get(u));
                            (u.clone(), key.cloned().unwrap_or_default())
                        })
                        .collect();
                    (s.clone(), combined_key(&config, &inputs))
                })
                .collect();
            cx.keys.insert(n.id.clone(), combined_key(&config, &per));
            cx.session_keys.insert(n.id.clone(), per);
        }
        let stale = sessions
            .iter()
            .map(|s| {
                let members = group
                    .iter()
                    .copied()
                    .filter(|n| !cx.fresh_part(n, s, &cx.session_keys[&n.id][s]))
                    .collect();
                (s.clone(), members)
            })
            .collect();
        let gone = group
            .iter()
            .filter_map(|n| {
                let rec = cx.manifest.stages.get(&n.id)?;
                let gone: Vec<String> = rec
                    .sessions
                    .keys()
                    .filter(|s| !sessions.contains(s))
                    .cloned()
                    .collect();
                (!gone.is_empty()).then(|| (n.id.clone(), gone))
            })
            .collect();
        Self {
            sessions: stale,
            gone,
        }
    }

    /// Whether nothing is stale and nothing is gone.
    pub(super) fn is_fresh(&self) -> bool {
        self.gone.is_empty() && self.sessions.iter().all(|(_, m)| m.is_empty())
    }

    /// The members stale for at least one session, in group order.
    pub(super) fn stale_members(&self, group: &[&'p Node]) -> Vec<&'p Node> {
        group
            .iter()
            .copied()
            .filter(|n| {
                self.sessions
                    .iter()
                    .any(|(_, m)| m.iter().any(|s| s.id == n.id))
            })
            .collect()
    }

    /// How many sessions `n` processes, keeps and removes under this plan.
    pub(super) fn counts(&self, n: &Node) -> SessionCounts {
        let processed = self
            .sessions
            .iter()
            .filter(|(_, m)| m.iter().any(|s| s.id == n.id))
            .count();
        SessionCounts {
            processed,
            kept: self.sessions.len() - processed,
            removed: self.gone.get(&n.id).map_or(0, Vec::len),
        }
    }
}

/// The record of the frame stage `n` in the manifest, made when it has none. It is marked
/// unfinished (an empty key) until [`finish`] gives it its key.
fn record_of<'m>(cx: &'m mut Ctx<'_>, n: &Node) -> &'m mut StageRecord {
    let inputs = input_keys(n, &cx.keys);
    let rec = cx.manifest.stages.entry(n.id.clone()).or_default();
    rec.kind = n.kind.clone();
    rec.version = crate::VERSION.to_string();
    rec.build = crate::BUILD_ID.to_string();
    rec.config_hash = config_hash(n);
    rec.input_hashes = inputs;
    rec.key = String::new();
    rec
}

/// Sum a record's per-session rows and losses into its tables and `lost`.
fn total(n: &Node, rec: &mut StageRecord) {
    rec.tables = n
        .outputs
        .iter()
        .map(|decl| {
            let rows = rec
                .sessions
                .values()
                .filter_map(|p| p.rows.get(&decl.name))
                .sum();
            (decl.name.clone(), TableRecord::of(decl, rows))
        })
        .collect();
    let mut lost = Lost::default();
    for p in rec.sessions.values() {
        if let Some(l) = &p.lost {
            lost.add(l);
        }
    }
    rec.lost = lost.any().then_some(lost);
}

/// Remove the partitions of the sessions that are gone, from the tables and the manifest.
pub(super) fn remove_gone(
    cx: &mut Ctx<'_>,
    group: &[&Node],
    plan: &SessionPlan<'_>,
) -> Result<(), RunError> {
    let _commit = cx.commit()?;
    for n in group {
        let Some(gone) = plan.gone.get(&n.id) else {
            continue;
        };
        for s in gone {
            for decl in &n.outputs {
                TableWriter::remove_partition(cx.run_dir(), decl, s).map_err(|source| {
                    RunError::Table {
                        id: n.id.clone(),
                        source,
                    }
                })?;
            }
            let rec = record_of(cx, n);
            rec.sessions.remove(s);
            total(n, rec);
        }
    }
    cx.save()
}

/// Record that the members `written` made their partitions of `session` (rows per member, in
/// `written` order), and save the manifest: a run cut short after this resumes at the next
/// session. The caller holds the commit in which the partitions moved into their tables. The session's lost frames go to the first member written, and no other member of the
/// group keeps any for the session, so a run counts them once.
pub(super) fn record_session(
    cx: &mut Ctx<'_>,
    group: &[&Node],
    session: &str,
    written: &[(&Node, u64)],
    lost: Option<Lost>,
) -> Result<(), RunError> {
    let mut lost = lost;
    for n in group {
        if let Some(p) = cx
            .manifest
            .stages
            .get_mut(&n.id)
            .and_then(|r| r.sessions.get_mut(session))
        {
            p.lost = None;
        }
    }
    for &(n, rows) in written {
        let key = cx.session_keys[&n.id][session].clone();
        let table = n
            .outputs
            .first()
            .map(|t| t.name.clone())
            .unwrap_or_default();
        let rec = record_of(cx, n);
        rec.sessions.insert(
            session.to_string(),
            SessionPart {
                key,
                rows: BTreeMap::from([(table, rows)]),
                lost: lost.take(),
                ..SessionPart::default()
            },
        );
    }
    for n in group {
        if let Some(rec) = cx.manifest.stages.get_mut(&n.id) {
            total(n, rec);
        }
    }
    cx.save()
}

/// A pass is over: give each member that ran its key and timing, and report every member.
pub(super) fn finish(
    cx: &mut Ctx<'_>,
    group: &[&Node],
    plan: &SessionPlan<'_>,
    seconds: f64,
) -> Result<(), RunError> {
    let _commit = cx.commit()?;
    for n in group {
        let counts = plan.counts(n);
        if counts.processed == 0 && counts.removed == 0 {
            cx.skip(n);
        } else {
            let key = cx.keys[&n.id].clone();
            let rec = record_of(cx, n);
            rec.key = key;
            rec.seconds = seconds;
            rec.finished_unix_ms = super::context::now_ms();
            total(n, rec);
            cx.ran(n, seconds);
        }
        if let Some(o) = cx.outcomes.last_mut() {
            o.sessions = Some(counts);
        }
    }
    cx.save()
}
