//! The simulator's ground truth, as recorded on `/sim/apples` (JSON, one message per colour
//! frame, log time = the colour frame's stamp).
//!
//! Real recordings never have this topic; when a bag has it, the `gt_apples` stage turns it into
//! a table and perception can be measured against it.

use serde::{Deserialize, Serialize};

/// The default ground-truth topic.
pub const TOPIC: &str = "/sim/apples";

/// The apples of one colour frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtFrame {
    /// Frame number in the session (the simulator's count, before any pairing).
    pub frame: u32,
    /// The colour frame's header stamp, ns.
    pub stamp_ns: i64,
    /// Every apple whose centre projects into the colour image or of which a pixel is visible.
    pub apples: Vec<GtApple>,
}

/// One apple as the colour camera sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtApple {
    /// Stable id of the apple within its session.
    pub id: u64,
    /// Centre in the colour camera's optical frame (x right, y down, z forward), metres.
    pub centre: [f64; 3],
    /// Radius, metres.
    pub radius: f64,
    /// Visible share of the apple's silhouette in the colour image, 0–1.
    pub visible_fraction: f64,
    /// Tight box of the full silhouette, clipped to the image: x0, y0, x1, y1 in colour pixels.
    pub bbox: [f64; 4],
    /// Tight box of the visible pixels, when any are visible.
    pub visible_bbox: Option<[f64; 4]>,
    /// Whether it hangs in the next row (behind the fruit wall, out of reach).
    pub next_row: bool,
}

/// Parse one `/sim/apples` message.
pub fn parse(data: &[u8]) -> Result<GtFrame, String> {
    serde_json::from_slice(data).map_err(|e| format!("ground truth message does not parse: {e}"))
}
