//! Drawing figures: the shipped font and the chart primitives every figure is built from.
//!
//! plotters draws text through ab_glyph, which loads no system fonts; [`ensure_font`] registers
//! DejaVu Sans (src/plot/DejaVuSans.ttf, licence beside it) as `sans-serif` once per process,
//! so figures render the same on every machine. [`charts`] draws bars and lines (log axes,
//! bands) as PNG and SVG. This module depends on nothing else in the crate.

pub mod charts;

use std::sync::Once;

static FONT: Once = Once::new();

/// The font's bytes.
const DEJAVU_SANS: &[u8] = include_bytes!("DejaVuSans.ttf");

/// Register the shipped font as `sans-serif` (idempotent; call before drawing any text).
pub fn ensure_font() {
    FONT.call_once(|| {
        // The bytes are a valid TrueType file checked into the repo; a failure would only mean
        // text is not drawn, which the figure tests would catch.
        let _ = plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            DEJAVU_SANS,
        );
    });
}
