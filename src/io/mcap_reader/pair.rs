//! Pairing colour with depth by header stamp: each message used once, nearest within the
//! tolerance.

use super::*;

fn nearest(sorted: &[MsgMeta], stamp: i64) -> Option<(usize, i64)> {
    let i = sorted.partition_point(|m| m.stamp_ns < stamp);
    let mut best: Option<(usize, i64)> = None;
    for j in [i.wrapping_sub(1), i] {
        if let Some(m) = sorted.get(j) {
            let d = m.stamp_ns.saturating_sub(stamp);
            if best.is_none_or(|(_, bd)| d.saturating_abs() < bd.saturating_abs()) {
                best = Some((j, d));
            }
        }
    }
    best
}

/// Pair colour with depth: candidate pairs are each message's nearest neighbours of the other
/// role within tolerance (two per message, so the work stays linear even when stamps repeat),
/// taken greedily by smallest |Δt| so each message is used once (deterministic; ties by colour
/// order).
pub fn pair(rgb: &[MsgMeta], depth: &[MsgMeta], tol_ms: f64) -> (Vec<FramePair>, Vec<Unpaired>) {
    let tol_ns = if tol_ms.is_finite() && tol_ms > 0.0 {
        (tol_ms * 1e6).min(1e15) as i64
    } else {
        0
    };
    let mut cands: Vec<(i64, usize, usize)> = Vec::new();
    let mut consider = |i: usize, j: usize| {
        let d = depth[j]
            .stamp_ns
            .saturating_sub(rgb[i].stamp_ns)
            .saturating_abs();
        if d <= tol_ns {
            cands.push((d, i, j));
        }
    };
    for (i, r) in rgb.iter().enumerate() {
        let lb = depth.partition_point(|d| d.stamp_ns < r.stamp_ns);
        for j in [lb.wrapping_sub(1), lb] {
            if j < depth.len() {
                consider(i, j);
            }
        }
    }
    for (j, d) in depth.iter().enumerate() {
        let lb = rgb.partition_point(|r| r.stamp_ns < d.stamp_ns);
        for i in [lb.wrapping_sub(1), lb] {
            if i < rgb.len() {
                consider(i, j);
            }
        }
    }
    cands.sort_unstable();
    cands.dedup();
    let mut rgb_used = vec![false; rgb.len()];
    let mut depth_used = vec![false; depth.len()];
    let mut frames = Vec::new();
    for (_, i, j) in cands {
        if !rgb_used[i] && !depth_used[j] {
            rgb_used[i] = true;
            depth_used[j] = true;
            frames.push(FramePair {
                rgb: i,
                depth: j,
                dt_ms: depth[j].stamp_ns.saturating_sub(rgb[i].stamp_ns) as f64 / 1e6,
                gt: None,
            });
        }
    }
    frames.sort_by_key(|f| (rgb[f.rgb].stamp_ns, f.rgb));
    let mut unpaired = Vec::new();
    for (i, r) in rgb.iter().enumerate().filter(|(i, _)| !rgb_used[*i]) {
        let _ = i;
        unpaired.push(Unpaired {
            role: RoleKind::Rgb,
            stamp_ns: r.stamp_ns,
            nearest_dt_ms: nearest(depth, r.stamp_ns).map(|(_, d)| d as f64 / 1e6),
        });
    }
    for (_, d) in depth.iter().enumerate().filter(|(j, _)| !depth_used[*j]) {
        unpaired.push(Unpaired {
            role: RoleKind::Depth,
            stamp_ns: d.stamp_ns,
            nearest_dt_ms: nearest(rgb, d.stamp_ns).map(|(_, x)| -(x as f64) / 1e6),
        });
    }
    (frames, unpaired)
}
