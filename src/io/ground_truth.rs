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
    /// Tight box of the full silhouette, clipped to the image: x0, y0, x1, y1 in colour pixels,
    /// pixel-edge coordinates as the detections' (a box over pixels 10..=19 has x0 = 10,
    /// x1 = 20).
    pub bbox: [f64; 4],
    /// Tight box of the visible pixels, when any are visible.
    pub visible_bbox: Option<[f64; 4]>,
    /// Whether it hangs in the next row (behind the fruit wall, out of reach).
    pub next_row: bool,
}

/// Why a `/sim/apples` message cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum GroundTruthError {
    /// The message is not the ground truth's JSON.
    #[error("ground truth message does not parse: {source}")]
    Parse {
        /// What the JSON reader found.
        #[source]
        source: serde_json::Error,
    },
    /// An apple has a non-finite number or a box whose corners are swapped.
    #[error(
        "ground truth of frame {frame}: apple {apple} has a non-finite value or an inverted box"
    )]
    BadApple {
        /// The frame number in the message.
        frame: u32,
        /// The apple's id.
        apple: u64,
    },
}

/// Parse one `/sim/apples` message.
pub fn parse(data: &[u8]) -> Result<GtFrame, GroundTruthError> {
    let f: GtFrame =
        serde_json::from_slice(data).map_err(|source| GroundTruthError::Parse { source })?;
    for a in &f.apples {
        let boxes = std::iter::once(a.bbox).chain(a.visible_bbox);
        let finite = a.centre.iter().all(|v| v.is_finite())
            && a.radius.is_finite()
            && a.visible_fraction.is_finite();
        let ordered = boxes
            .into_iter()
            .all(|b| b.iter().all(|v| v.is_finite()) && b[0] <= b[2] && b[1] <= b[3]);
        if !finite || !ordered {
            return Err(GroundTruthError::BadApple {
                frame: f.frame,
                apple: a.id,
            });
        }
    }
    Ok(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corrupt_boxes_are_errors_naming_the_frame() {
        let ok = br#"{"frame":3,"stamp_ns":1,"apples":[{"id":7,"centre":[0,0,1],"radius":0.04,"visible_fraction":1,"bbox":[1,1,2,2],"visible_bbox":null,"next_row":false}]}"#;
        assert!(parse(ok).is_ok());
        let bad = String::from_utf8_lossy(ok).replace("[1,1,2,2]", "[5,1,2,2]");
        let e = parse(bad.as_bytes()).unwrap_err();
        assert!(
            matches!(e, GroundTruthError::BadApple { frame: 3, apple: 7 }),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "ground truth of frame 3: apple 7 has a non-finite value or an inverted box"
        );
        let huge = String::from_utf8_lossy(ok).replace("[1,1,2,2]", "[1,1,1e400,2]");
        assert!(parse(huge.as_bytes()).is_err());
        let e = parse(b"{").unwrap_err();
        assert!(matches!(e, GroundTruthError::Parse { .. }), "{e:?}");
        assert!(
            e.to_string()
                .starts_with("ground truth message does not parse: "),
            "{e}"
        );
    }
}
