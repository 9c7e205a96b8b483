//! `kind: folders` — Kinect image folders (docs/design.md §3.2) as a frame source: colour BMP
//! and depth PNG pairs selected by patterns, recorded losslessly into ROS 2 MCAP under the run
//! directory once ([`crate::io::folders`]), then read like an `mcap` source, with its tables.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{InputTable, Kind, Operator, Role, SchemaProblem, SourceSpec, TableDecl};

/// Config of a `folders` source: Kinect image folders (colour BMP + depth PNG pairs), recorded
/// into ROS 2 MCAP under the run directory and then read like an `mcap` source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FoldersSourceConfig {
    /// Colour files with `{session}` and `{frame}` captures, e.g.
    /// `data/kinect/{session}/rgb_{frame}.bmp` (relative to the working directory).
    pub rgb: String,
    /// Depth files (16-bit PNG, mm) with the same captures, e.g. `data/kinect/{session}/depth_{frame}.png`.
    pub depth: String,
    /// Colour camera calibration (ROS camera_calibration or OpenCV YAML).
    pub rgb_calibration: String,
    /// Depth camera calibration (ROS camera_calibration or OpenCV YAML).
    pub depth_calibration: String,
    /// Time between frames in milliseconds (image folders carry no stamps).
    #[serde(default = "default_frame_period_ms")]
    #[schemars(range(min = 0.001, max = 1000000.0))]
    pub frame_period_ms: f64,
    /// `arm_base` → colour optical frame translation in metres (rotation identity; paper value).
    #[serde(default = "default_arm_translation_m")]
    pub arm_translation_m: [f64; 3],
}

fn default_frame_period_ms() -> f64 {
    1000.0 / 15.0
}

fn default_arm_translation_m() -> [f64; 3] {
    [0.76, 0.44, 0.485]
}

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "Reads Kinect image folders (the paper's layout): colour BMP and \
16-bit depth PNG pairs selected by `{session}`/`{frame}` patterns, with camera-calibration YAML. \
They are recorded (losslessly) into ROS 2 MCAP under the run directory once, then read like the \
`mcap` source; the same tables result.";

impl Kind for FoldersSourceConfig {
    const NAME: &'static str = "folders";
    const ROLE: Role = Role::Source;
    const SUMMARY: &'static str = SUMMARY;

    fn table_names(id: &str) -> Vec<String> {
        super::mcap::outputs(id).into_iter().map(|t| t.name).collect()
    }

    fn outputs(&self, id: &str, _: &[InputTable]) -> Result<Vec<TableDecl>, SchemaProblem> {
        Ok(super::mcap::outputs(id))
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Source(Box::new(SourceSpec::Folders(self.clone()))))
    }
}
