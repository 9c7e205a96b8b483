//! `reachflow inspect FILE.mcap`: topics with message counts, schemas, encodings, the time
//! range, and — for a damaged file — what is wrong and at which byte.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

use crate::io::mcap_scan::{self, Event, Mode, WalkError};

#[derive(Default)]
struct TopicStats {
    schema: String,
    schema_encoding: String,
    message_encoding: String,
    count: u64,
    first: u64,
    last: u64,
    bytes: u64,
}

fn fmt_time(ns: u64) -> String {
    format!("{}.{:09}", ns / 1_000_000_000, ns % 1_000_000_000)
}

/// Print the description; exit code 0 for an intact file, 3 when damage was found.
pub fn run(file: &Path) -> Result<i32> {
    let f = std::fs::File::open(file).with_context(|| format!("cannot open {}", file.display()))?;
    let len = f.metadata()?.len();
    if len == 0 {
        anyhow::bail!("{}: the file is empty, not an MCAP file", file.display());
    }
    // SAFETY: read-only mapping of a file reachflow does not modify.
    let map = unsafe { memmap2::Mmap::map(&f) }
        .with_context(|| format!("cannot map {}", file.display()))?;
    let mut topics: BTreeMap<String, TopicStats> = BTreeMap::new();
    let mut session: Option<String> = None;
    let mut visit = |ev: Event<'_>| -> Result<(), String> {
        match ev {
            Event::Message(m) => {
                let t = topics.entry(m.channel.topic.clone()).or_default();
                if t.count == 0 {
                    if let Some(s) = &m.channel.schema {
                        t.schema = s.name.clone();
                        t.schema_encoding = s.encoding.clone();
                    }
                    t.message_encoding = m.channel.message_encoding.clone();
                    t.first = m.log_time;
                }
                t.count += 1;
                t.first = t.first.min(m.log_time);
                t.last = t.last.max(m.log_time);
                t.bytes += m.data.len() as u64;
            }
            Event::Metadata { name, entries, .. } => {
                if name == "session" {
                    session = entries.get("name").cloned();
                }
            }
        }
        Ok(())
    };
    let report = match mcap_scan::walk_parallel(&map, Mode::Recover, &mut visit) {
        Ok(r) => r,
        Err(WalkError::Corrupt { offset, what }) => {
            anyhow::bail!("{}: corrupt at byte {offset}: {what}", file.display())
        }
        Err(WalkError::Visitor(w)) => anyhow::bail!("{}: {w}", file.display()),
    };
    // Message-level damage (a colour, depth, calibration or tf message whose CDR does not
    // decode) is only visible to the ROS 2 reader: ask it too, with the default topics.
    let opts = crate::io::mcap_reader::ReadOptions {
        topics: crate::io::mcap_reader::Topics::default(),
        mode: Mode::Recover,
        sync_tolerance_ms: 20.0,
    };
    let mut report = report;
    if let Ok(idx) = crate::io::mcap_reader::index_file(file, &opts) {
        // No `session` metadata record (or a damaged one): the name a run gives the session.
        if session.is_none() {
            session = Some(format!("{} (from the file name)", idx.session));
        }
        for d in idx.report.damage {
            if !report.damage.contains(&d) {
                report.damage.push(d);
            }
        }
        report.damage.sort_by_key(|d| d.offset);
    }
    let mut out = std::io::stdout().lock();
    writeln!(out, "file:     {} ({len} bytes)", file.display())?;
    if let Some(s) = &session {
        writeln!(out, "session:  {s}")?;
    }
    writeln!(out, "messages: {}", report.messages)?;
    let first = topics.values().map(|t| t.first).min();
    let last = topics.values().map(|t| t.last).max();
    if let (Some(a), Some(b)) = (first, last) {
        writeln!(
            out,
            "time:     {} .. {} ({:.3} s)",
            fmt_time(a),
            fmt_time(b),
            (b.saturating_sub(a)) as f64 / 1e9
        )?;
    }
    writeln!(out, "topics:")?;
    let w = topics.keys().map(String::len).max().unwrap_or(5).max(5);
    writeln!(
        out,
        "  {:<w$}  {:>8}  {:>12}  {:<34}  {:<9}  message-enc",
        "topic", "messages", "bytes", "schema", "schema-enc"
    )?;
    for (name, t) in &topics {
        writeln!(
            out,
            "  {:<w$}  {:>8}  {:>12}  {:<34}  {:<10}  {}",
            name,
            t.count,
            t.bytes,
            if t.schema.is_empty() {
                "(none)"
            } else {
                &t.schema
            },
            t.schema_encoding,
            t.message_encoding
        )?;
    }
    if report.orphan_messages > 0 {
        writeln!(
            out,
            "messages on undefined channels: {}",
            report.orphan_messages
        )?;
    }
    if report.damage.is_empty() {
        writeln!(out, "damage:   none")?;
        return Ok(super::EXIT_OK);
    }
    writeln!(
        out,
        "damage:   {} place(s), {} bytes, {} record(s), {} chunk(s) unreadable",
        report.damage.len(),
        report.lost_bytes(),
        report.lost_records(),
        report.lost_chunks
    )?;
    for d in &report.damage {
        let given_up = match (d.records, d.bytes) {
            (0, 0) => String::new(),
            (0, b) => format!(" ({b} bytes lost)"),
            (1, _) => " (1 record lost)".to_string(),
            (r, _) => format!(" ({r} records lost)"),
        };
        writeln!(out, "  byte {}: {}{given_up}", d.offset, d.what)?;
    }
    Ok(super::EXIT_INPUT_LOST)
}
