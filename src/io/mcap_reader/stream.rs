//! Pass 2: stream a session's paired frames, holding only frames whose partner has not arrived.

use std::collections::HashMap;

use super::index::{guarded, map_file, with_hint};
use super::*;
use crate::io::mcap_scan::{self, Event, Mode, WalkError};
use crate::io::ros2::MsgType;

/// The two payloads of one paired frame, as serialized CDR messages.
#[derive(Debug, Clone)]
pub struct RawFrame {
    /// Frame number in the session.
    pub frame: u32,
    /// The colour message (CDR) and its type.
    pub rgb: (MsgType, Vec<u8>),
    /// The depth message (CDR) and its type.
    pub depth: (MsgType, Vec<u8>),
    /// Byte offsets of the records holding the colour and depth messages.
    pub offsets: (u64, u64),
    /// The ground-truth message (JSON), when the bag has one for this frame.
    pub gt: Option<Vec<u8>>,
}

/// Pass 2: walk the file again and call `on_frame` for every paired frame, in file order of
/// completion. Holds only frames still waiting for their partner.
pub fn stream_frames(
    index: &SessionIndex,
    mode: Mode,
    on_frame: &mut dyn FnMut(RawFrame) -> Result<(), String>,
) -> Result<(), ReadError> {
    guarded(&index.file, || stream_inner(index, mode, on_frame))
}

/// Most payload bytes held while waiting for partners during streaming (bounded memory).
pub const MAX_PENDING_BYTES: usize = 512 << 20;

/// The payloads of a frame gathered so far: colour, depth, ground truth.
#[derive(Default)]
struct Partial {
    rgb: Option<Vec<u8>>,
    depth: Option<Vec<u8>>,
    gt: Option<Vec<u8>>,
}

fn stream_inner(
    index: &SessionIndex,
    mode: Mode,
    on_frame: &mut dyn FnMut(RawFrame) -> Result<(), String>,
) -> Result<(), ReadError> {
    let map = map_file(&index.file)?;
    // ordinal -> (frame, part: 0 colour, 1 depth, 2 ground truth)
    let mut needed: HashMap<u64, (u32, u8)> = HashMap::with_capacity(index.frames.len() * 3);
    for (n, f) in index.frames.iter().enumerate() {
        needed.insert(index.rgb[f.rgb].ordinal, (n as u32, 0));
        needed.insert(index.depth[f.depth].ordinal, (n as u32, 1));
        if let Some(g) = f.gt {
            needed.insert(g, (n as u32, 2));
        }
    }
    let mut pending: HashMap<u32, Partial> = HashMap::new();
    let mut pending_bytes = 0usize;
    let mut visit = |ev: Event<'_>| -> Result<(), String> {
        let Event::Message(m) = ev else {
            return Ok(());
        };
        let Some(&(frame, part)) = needed.get(&m.ordinal) else {
            return Ok(());
        };
        let pair = &index.frames[frame as usize];
        let slot = pending.entry(frame).or_default();
        pending_bytes += m.data.len();
        match part {
            0 => slot.rgb = Some(m.data.to_vec()),
            1 => slot.depth = Some(m.data.to_vec()),
            _ => slot.gt = Some(m.data.to_vec()),
        }
        if pending_bytes > MAX_PENDING_BYTES {
            return Err(format!(
                "more than {} MiB of colour/depth messages wait for their partners; the file's \
                 colour and depth messages are too far apart in log order to stream",
                MAX_PENDING_BYTES >> 20
            ));
        }
        let complete =
            slot.rgb.is_some() && slot.depth.is_some() && (pair.gt.is_none() || slot.gt.is_some());
        if complete
            && let Some(Partial {
                rgb: Some(r),
                depth: Some(d),
                gt,
            }) = pending.remove(&frame)
        {
            pending_bytes =
                pending_bytes.saturating_sub(r.len() + d.len() + gt.as_ref().map_or(0, Vec::len));
            on_frame(RawFrame {
                frame,
                rgb: (index.rgb[pair.rgb].msg_type, r),
                depth: (index.depth[pair.depth].msg_type, d),
                offsets: (index.rgb[pair.rgb].offset, index.depth[pair.depth].offset),
                gt,
            })?;
        }
        Ok(())
    };
    match mcap_scan::walk(&map, mode, &mut visit) {
        Ok(_) => Ok(()),
        Err(WalkError::Corrupt { offset, what }) => Err(ReadError::Corrupt {
            file: index.file.clone(),
            offset,
            what: with_hint(what, mode),
        }),
        Err(WalkError::Visitor(what)) => Err(ReadError::Content {
            file: index.file.clone(),
            what,
        }),
    }
}
