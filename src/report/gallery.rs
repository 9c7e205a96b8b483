//! Figures that stages drew during the run, copied into the report so it stands alone: the
//! workspace envelope views of `envelope` stages (paper Fig. 3) and the qualitative frame of an
//! `overlays` stage coloured by reachability (paper Fig. 5).

use std::path::{Path, PathBuf};

use super::data::RunData;
use super::{Figure, Item, Section};

/// Copy `from` to `out/name`; returns the name.
fn copy(from: &Path, out: &Path, name: &str) -> Result<String, String> {
    let to = out.join(name);
    let bytes = std::fs::read(from).map_err(|e| format!("{}: {e}", from.display()))?;
    super::write_file(&to, &bytes)?;
    Ok(name.to_string())
}

/// The envelope views of envelope stage `id`, as the stage wrote them under
/// `<run>/_envelope/<id>/`.
pub fn envelope(data: &RunData<'_>, id: &str, out: &Path) -> Result<Option<Section>, String> {
    let dir = data.run_dir.join("_envelope").join(id);
    let mut items = Vec::new();
    for (view, what) in [
        ("top", "seen from above (x forward, y left)"),
        ("side", "seen from the side (x forward, z up)"),
        ("front", "seen from the front (y left, z up)"),
    ] {
        let png = dir.join(format!("{view}.png"));
        if !png.is_file() {
            continue;
        }
        let svg = dir.join(format!("{view}.svg"));
        items.push(Item::Figure(Figure {
            png: copy(&png, out, &format!("{id}_{view}.png"))?,
            svg: if svg.is_file() {
                Some(copy(&svg, out, &format!("{id}_{view}.svg"))?)
            } else {
                None
            },
            caption: format!(
                "The arm's reachable workspace {what}, with the run's labelled candidates: \
                 reachable cyan, blocked orange, unreachable purple."
            ),
        }));
    }
    Ok((!items.is_empty()).then(|| Section {
        title: format!("Workspace envelope (`{id}`)"),
        intro: "The region the arm reaches with its gripper horizontal, sampled over its joint \
                space, in three views (paper Fig. 3)."
            .into(),
        items,
    }))
}

/// The frame of overlays table `id` with the most labelled candidates, if the stage coloured
/// its boxes by reachability (a labels table among its inputs).
pub fn qualitative_frame(
    data: &RunData<'_>,
    id: &str,
    out: &Path,
) -> Result<Option<Section>, String> {
    if !data.has_table(id, &["png", "reachable", "unreachable"]) {
        return Ok(None);
    }
    let best = data.text_table(
        &format!("qualitative frame of `{id}`"),
        &format!(
            "SELECT session, frame, png, reachable, unreachable, boxes FROM \"{id}\" \
             WHERE reachable IS NOT NULL AND reachable + unreachable > 0 \
             ORDER BY reachable + unreachable DESC, least(reachable, unreachable) DESC, \
                      session, frame LIMIT 1"
        ),
    )?;
    let Some(row) = best.rows.first() else {
        return Ok(None);
    };
    let (session, frame, reach, unreach, boxes) = (&row[0], &row[1], &row[3], &row[4], &row[5]);
    // Where the stage writes its frames, from the run directory (the `png` column holds the
    // path as seen from where the run was started).
    let from = data
        .run_dir
        .join("_overlays")
        .join(id)
        .join(session)
        .join(format!("frame_{:0>6}.png", frame));
    let from = if from.is_file() {
        from
    } else {
        PathBuf::from(&row[2])
    };
    let name = copy(&from, out, &format!("{id}_qualitative.png")).map_err(|e| {
        format!("{e} (the `{id}` stage's frame; run the pipeline again with --force)")
    })?;
    Ok(Some(Section {
        title: "A qualitative frame".into(),
        intro: "One colour frame with the detector's boxes and confidences, coloured by the IK \
                oracle's verdict (paper Fig. 5)."
            .into(),
        items: vec![Item::Figure(Figure {
            png: name,
            svg: None,
            caption: format!(
                "Session {session}, frame {frame}: {reach} reachable apples in cyan, {unreach} \
                 unreachable in purple; of {boxes} boxes, those in orange were not labelled \
                 (their depth status is not `ok`: no depth, a boundary, out of range or a box too \
                 small for its depth). The \
                 frame with the most labelled candidates of `{id}`."
            ),
        })],
    }))
}
