//! `kind: mcap` — ROS 2 MCAP recordings as a frame source (docs/design.md §3.1).
//!
//! One file is one session. The source pairs colour and depth messages by header stamp and writes
//! three tables: `<id>` (one row per paired frame, metadata only), `<id>_sessions` (one row per
//! file: counts, calibration, the arm extrinsic from /tf_static, what was lost) and
//! `<id>_unpaired` (every colour or depth message left without a partner). Reading lives in
//! [`crate::io::mcap_reader`]; this file owns the config and the table schemas.

pub use crate::io::mcap_reader::Topics;
use datafusion::arrow::datatypes::{DataType, Field};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{InputTable, Kind, Operator, Role, SchemaProblem, SourceSpec, TableDecl};

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Reads ROS 2 MCAP bags (one file per session): colour as CompressedImage \
(JPEG/PNG) or raw Image (bgr8/rgb8), depth as Image 16UC1 (mm), 32FC1 (m) or `16UC1; png \
compressed`, both CameraInfo and /tf_static. Colour and depth are paired by header stamp. Writes \
`<id>` (frames), `<id>_sessions` and `<id>_unpaired`.";

/// Config of an `mcap` source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct McapSourceConfig {
    /// Glob patterns of the MCAP files to read, relative to the working directory. Each file is
    /// one session, named by its `session` metadata record or else its file stem.
    #[schemars(length(min = 1))]
    pub paths: Vec<String>,
    /// Topic names for each role; the first listed topic present in a file is used.
    #[serde(default)]
    pub topics: Topics,
    /// Largest colour–depth stamp difference that still pairs two messages, in milliseconds.
    #[serde(default = "default_sync_tolerance_ms")]
    #[schemars(range(min = 0.0, max = 10000.0))]
    pub sync_tolerance_ms: f64,
    /// What to do with a corrupt or truncated file: `fail` stops the run with the file and byte
    /// offset; `recover` uses the intact messages, counts the loss and exits with code 3.
    #[serde(default)]
    pub on_corrupt: OnCorrupt,
    /// Record sessions into `out_dir` first (built-in data): on first use, after an interrupted
    /// recording, or when these settings change; otherwise the recorded files are reused.
    #[serde(default)]
    pub generate: Option<Generate>,
}

fn default_sync_tolerance_ms() -> f64 {
    20.0
}

/// What a corrupt or truncated log does to the run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum OnCorrupt {
    /// Fail the run, naming the file and byte offset; no partial table is written.
    #[default]
    Fail,
    /// Keep every intact message, count what was lost, finish with exit code 3.
    Recover,
}

/// Built-in data: sessions recorded by reachflow itself when the `paths` match no file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Generate {
    /// Number of sessions (files) to record.
    #[schemars(range(min = 1))]
    pub sessions: u32,
    /// Frames per session.
    #[schemars(range(min = 1))]
    pub frames_per_session: u32,
    /// Total frames instead, split over the sessions as evenly as possible (the paper's
    /// dataset: 2,519 frames in 6 sessions).
    #[serde(default)]
    #[schemars(range(min = 1))]
    pub total_frames: Option<u32>,
    /// Seed; the same seed gives byte-identical files.
    #[serde(default)]
    pub seed: u64,
    /// Folder to record into; its `*.mcap` files must be matched by `paths`.
    pub out_dir: String,
    /// The orchard configurations to record, `sessions` sessions of each: built-in names
    /// (`standard`, `young_narrow`, `tall_dense`, `varying_distance`) or files of parameters
    /// (YAML, relative to the working directory). The standard orchard's files are
    /// `session-<nn>.mcap`, the others' `<config>-<nn>.mcap`.
    #[serde(default = "default_configs")]
    #[schemars(length(min = 1))]
    pub configs: Vec<String>,
}

fn default_configs() -> Vec<String> {
    vec!["standard".into()]
}

/// The frames table's columns (besides `session`).
pub fn frame_fields() -> Vec<Field> {
    vec![
        Field::new("frame", DataType::UInt32, false),
        Field::new("stamp_ns", DataType::Int64, false),
        Field::new("depth_stamp_ns", DataType::Int64, false),
        Field::new("sync_dt_ms", DataType::Float64, false),
        Field::new("log_time_ns", DataType::Int64, false),
        Field::new("rgb_topic", DataType::Utf8, false),
        Field::new("rgb_encoding", DataType::Utf8, false),
        Field::new("rgb_width", DataType::UInt32, true),
        Field::new("rgb_height", DataType::UInt32, true),
        Field::new("rgb_bytes", DataType::UInt64, false),
        Field::new("depth_topic", DataType::Utf8, false),
        Field::new("depth_encoding", DataType::Utf8, false),
        Field::new("depth_width", DataType::UInt32, true),
        Field::new("depth_height", DataType::UInt32, true),
        Field::new("depth_bytes", DataType::UInt64, false),
        Field::new("file", DataType::Utf8, false),
    ]
}

/// The sessions table's columns (besides `session`).
pub fn session_fields() -> Vec<Field> {
    let f = |n: &str| Field::new(n, DataType::Float64, true);
    let mut v = vec![
        Field::new("file", DataType::Utf8, false),
        Field::new("config", DataType::Utf8, true),
        Field::new("file_bytes", DataType::UInt64, false),
        Field::new("messages", DataType::UInt64, false),
        Field::new("rgb_messages", DataType::UInt64, false),
        Field::new("depth_messages", DataType::UInt64, false),
        Field::new("frames", DataType::UInt64, false),
        Field::new("unpaired_rgb", DataType::UInt64, false),
        Field::new("unpaired_depth", DataType::UInt64, false),
        Field::new("lost_bytes", DataType::UInt64, false),
        Field::new("lost_chunks", DataType::UInt64, false),
        Field::new("lost_messages", DataType::UInt64, false),
        Field::new("start_ns", DataType::Int64, true),
        Field::new("end_ns", DataType::Int64, true),
        Field::new("rgb_width", DataType::UInt32, true),
        Field::new("rgb_height", DataType::UInt32, true),
    ];
    for n in ["rgb_fx", "rgb_fy", "rgb_cx", "rgb_cy"] {
        v.push(f(n));
    }
    v.push(Field::new("depth_width", DataType::UInt32, true));
    v.push(Field::new("depth_height", DataType::UInt32, true));
    for n in [
        "depth_fx",
        "depth_fy",
        "depth_cx",
        "depth_cy",
        "tf_tx",
        "tf_ty",
        "tf_tz",
        "tf_qx",
        "tf_qy",
        "tf_qz",
        "tf_qw",
        "depth_tf_tx",
        "depth_tf_ty",
        "depth_tf_tz",
        "depth_tf_qx",
        "depth_tf_qy",
        "depth_tf_qz",
        "depth_tf_qw",
    ] {
        v.push(f(n));
    }
    v
}

/// The unpaired table's columns (besides `session`).
pub fn unpaired_fields() -> Vec<Field> {
    vec![
        Field::new("role", DataType::Utf8, false),
        Field::new("topic", DataType::Utf8, false),
        Field::new("stamp_ns", DataType::Int64, false),
        Field::new("nearest_dt_ms", DataType::Float64, true),
    ]
}

/// The three tables of a source with id `id`.
pub fn outputs(id: &str) -> Vec<TableDecl> {
    vec![
        TableDecl::by_session(id, frame_fields()),
        TableDecl::by_session(format!("{id}_sessions"), session_fields()),
        TableDecl::by_session(format!("{id}_unpaired"), unpaired_fields()),
    ]
}

/// Build the three tables' batches (in [`outputs`] order) from the session indexes.
pub fn batches(
    decls: &[TableDecl],
    indexes: &[crate::io::mcap_reader::SessionIndex],
) -> Result<Vec<datafusion::arrow::array::RecordBatch>, String> {
    use datafusion::arrow::array::{
        ArrayRef, Float64Builder, Int64Builder, RecordBatch, StringBuilder, UInt32Builder,
        UInt64Builder,
    };
    use std::sync::Arc;
    let [frames_decl, sessions_decl, unpaired_decl] = decls else {
        return Err(format!(
            "expected 3 table declarations, got {}",
            decls.len()
        ));
    };

    // frames
    let n: usize = indexes.iter().map(|i| i.frames.len()).sum();
    let mut session = StringBuilder::with_capacity(n, n * 8);
    let mut frame = UInt32Builder::with_capacity(n);
    let mut stamp = Int64Builder::with_capacity(n);
    let mut dstamp = Int64Builder::with_capacity(n);
    let mut dt = Float64Builder::with_capacity(n);
    let mut logt = Int64Builder::with_capacity(n);
    let mut rtopic = StringBuilder::new();
    let mut renc = StringBuilder::new();
    let mut rw = UInt32Builder::with_capacity(n);
    let mut rh = UInt32Builder::with_capacity(n);
    let mut rbytes = UInt64Builder::with_capacity(n);
    let mut dtopic = StringBuilder::new();
    let mut denc = StringBuilder::new();
    let mut dw = UInt32Builder::with_capacity(n);
    let mut dh = UInt32Builder::with_capacity(n);
    let mut dbytes = UInt64Builder::with_capacity(n);
    let mut file = StringBuilder::new();
    for idx in indexes {
        let fname = idx.file.display().to_string();
        for (k, p) in idx.frames.iter().enumerate() {
            let (r, d) = (&idx.rgb[p.rgb], &idx.depth[p.depth]);
            session.append_value(&idx.session);
            frame.append_value(k as u32);
            stamp.append_value(r.stamp_ns);
            dstamp.append_value(d.stamp_ns);
            dt.append_value(p.dt_ms);
            logt.append_value(r.log_time_ns);
            rtopic.append_value(&idx.rgb_topic);
            renc.append_value(&r.encoding);
            rw.append_option(r.width);
            rh.append_option(r.height);
            rbytes.append_value(r.bytes);
            dtopic.append_value(&idx.depth_topic);
            denc.append_value(&d.encoding);
            dw.append_option(d.width);
            dh.append_option(d.height);
            dbytes.append_value(d.bytes);
            file.append_value(&fname);
        }
    }
    let cols: Vec<ArrayRef> = vec![
        Arc::new(session.finish()),
        Arc::new(frame.finish()),
        Arc::new(stamp.finish()),
        Arc::new(dstamp.finish()),
        Arc::new(dt.finish()),
        Arc::new(logt.finish()),
        Arc::new(rtopic.finish()),
        Arc::new(renc.finish()),
        Arc::new(rw.finish()),
        Arc::new(rh.finish()),
        Arc::new(rbytes.finish()),
        Arc::new(dtopic.finish()),
        Arc::new(denc.finish()),
        Arc::new(dw.finish()),
        Arc::new(dh.finish()),
        Arc::new(dbytes.finish()),
        Arc::new(file.finish()),
    ];
    let mut cols = cols;
    cols.rotate_left(1); // session goes last
    let frames =
        RecordBatch::try_new(frames_decl.schema.clone(), cols).map_err(|e| e.to_string())?;

    // sessions
    let mut cols: Vec<ArrayRef> = Vec::new();
    let s = |f: &dyn Fn(&crate::io::mcap_reader::SessionIndex) -> String| -> ArrayRef {
        let mut b = StringBuilder::new();
        for i in indexes {
            b.append_value(f(i));
        }
        Arc::new(b.finish())
    };
    let u = |f: &dyn Fn(&crate::io::mcap_reader::SessionIndex) -> u64| -> ArrayRef {
        let mut b = UInt64Builder::new();
        for i in indexes {
            b.append_value(f(i));
        }
        Arc::new(b.finish())
    };
    let i64o = |f: &dyn Fn(&crate::io::mcap_reader::SessionIndex) -> Option<i64>| -> ArrayRef {
        let mut b = Int64Builder::new();
        for i in indexes {
            b.append_option(f(i));
        }
        Arc::new(b.finish())
    };
    let u32o = |f: &dyn Fn(&crate::io::mcap_reader::SessionIndex) -> Option<u32>| -> ArrayRef {
        let mut b = UInt32Builder::new();
        for i in indexes {
            b.append_option(f(i));
        }
        Arc::new(b.finish())
    };
    let f64o = |f: &dyn Fn(&crate::io::mcap_reader::SessionIndex) -> Option<f64>| -> ArrayRef {
        let mut b = Float64Builder::new();
        for i in indexes {
            b.append_option(f(i));
        }
        Arc::new(b.finish())
    };
    cols.push(s(&|i| i.session.clone()));
    cols.push(s(&|i| i.file.display().to_string()));
    cols.push({
        let mut b = StringBuilder::new();
        for i in indexes {
            b.append_option(i.config.as_deref());
        }
        Arc::new(b.finish())
    });
    cols.push(u(&|i| i.file_bytes));
    cols.push(u(&|i| i.report.messages));
    cols.push(u(&|i| i.rgb.len() as u64));
    cols.push(u(&|i| i.depth.len() as u64));
    cols.push(u(&|i| i.frames.len() as u64));
    cols.push(u(&|i| {
        i.unpaired.iter().filter(|x| x.role.name() == "rgb").count() as u64
    }));
    cols.push(u(&|i| {
        i.unpaired
            .iter()
            .filter(|x| x.role.name() == "depth")
            .count() as u64
    }));
    cols.push(u(&|i| i.lost().0));
    cols.push(u(&|i| i.lost().1));
    cols.push(u(&|i| i.lost().2));
    cols.push(i64o(&|i| i.time_range.map(|t| t.0)));
    cols.push(i64o(&|i| i.time_range.map(|t| t.1)));
    cols.push(u32o(&|i| i.rgb_info.map(|c| c.width)));
    cols.push(u32o(&|i| i.rgb_info.map(|c| c.height)));
    cols.push(f64o(&|i| i.rgb_info.map(|c| c.fx)));
    cols.push(f64o(&|i| i.rgb_info.map(|c| c.fy)));
    cols.push(f64o(&|i| i.rgb_info.map(|c| c.cx)));
    cols.push(f64o(&|i| i.rgb_info.map(|c| c.cy)));
    cols.push(u32o(&|i| i.depth_info.map(|c| c.width)));
    cols.push(u32o(&|i| i.depth_info.map(|c| c.height)));
    cols.push(f64o(&|i| i.depth_info.map(|c| c.fx)));
    cols.push(f64o(&|i| i.depth_info.map(|c| c.fy)));
    cols.push(f64o(&|i| i.depth_info.map(|c| c.cx)));
    cols.push(f64o(&|i| i.depth_info.map(|c| c.cy)));
    for k in 0..3 {
        cols.push(f64o(&|i| i.tf.map(|t| t.t[k])));
    }
    for k in 0..4 {
        cols.push(f64o(&|i| i.tf.map(|t| t.q[k])));
    }
    for k in 0..3 {
        cols.push(f64o(&|i| i.depth_tf.map(|t| t.t[k])));
    }
    for k in 0..4 {
        cols.push(f64o(&|i| i.depth_tf.map(|t| t.q[k])));
    }
    cols.rotate_left(1);
    let sessions =
        RecordBatch::try_new(sessions_decl.schema.clone(), cols).map_err(|e| e.to_string())?;

    // unpaired
    let mut session = StringBuilder::new();
    let mut role = StringBuilder::new();
    let mut topic = StringBuilder::new();
    let mut stamp = Int64Builder::new();
    let mut near = Float64Builder::new();
    for idx in indexes {
        for u in &idx.unpaired {
            session.append_value(&idx.session);
            role.append_value(u.role.name());
            topic.append_value(if u.role.name() == "rgb" {
                &idx.rgb_topic
            } else {
                &idx.depth_topic
            });
            stamp.append_value(u.stamp_ns);
            near.append_option(u.nearest_dt_ms);
        }
    }
    let cols: Vec<ArrayRef> = vec![
        Arc::new(role.finish()),
        Arc::new(topic.finish()),
        Arc::new(stamp.finish()),
        Arc::new(near.finish()),
        Arc::new(session.finish()),
    ];
    let unpaired =
        RecordBatch::try_new(unpaired_decl.schema.clone(), cols).map_err(|e| e.to_string())?;
    Ok(vec![frames, sessions, unpaired])
}

impl Kind for McapSourceConfig {
    const NAME: &'static str = "mcap";
    const ROLE: Role = Role::Source;
    const SUMMARY: &'static str = SUMMARY;

    fn table_names(id: &str) -> Vec<String> {
        outputs(id).into_iter().map(|t| t.name).collect()
    }

    fn outputs(&self, id: &str, _: &[InputTable]) -> Result<Vec<TableDecl>, SchemaProblem> {
        if let Some(g) = &self.generate {
            let problem = |message: String| SchemaProblem {
                field: Some("generate"),
                message,
            };
            if g.configs.is_empty() {
                return Err(problem("`configs` lists no orchard configuration".into()));
            }
            let mut names = Vec::new();
            for spec in &g.configs {
                let c = crate::sim::config::OrchardConfig::resolve(spec)
                    .map_err(|e| problem(e.to_string()))?;
                if names.contains(&c.name) {
                    return Err(problem(format!(
                        "`configs` lists the configuration `{}` twice",
                        c.name
                    )));
                }
                names.push(c.name);
            }
        }
        Ok(outputs(id))
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Source(Box::new(SourceSpec::Mcap(self.clone()))))
    }
}
