//! Titled side-by-side panels in one picture, with a legend of the classes shown.

use super::font::{self, GLYPH_H};
use super::{Raster, RgbImage};

/// Picture background.
pub const BACKGROUND: [u8; 3] = [16, 16, 20];
/// Text colour.
pub const TEXT: [u8; 3] = [235, 235, 235];
const PAD: usize = 8;
const TITLE_SCALE: usize = 2;
const LEGEND_SCALE: usize = 2;
const SWATCH: usize = 14;

/// One legend entry: a colour and its name.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LegendEntry {
    /// Swatch colour.
    pub colour: [u8; 3],
    /// Label.
    pub name: String,
}

/// Lays out `panels` (title, image) left to right, each scaled to `height` pixels, titles
/// above, and the legend in rows below.
pub fn compose(panels: &[(String, RgbImage)], legend: &[LegendEntry], height: usize) -> RgbImage {
    let scaled: Vec<(&str, RgbImage)> = panels
        .iter()
        .map(|(t, img)| (t.as_str(), img.scaled_to_height(height)))
        .collect();
    let title_h = GLYPH_H * TITLE_SCALE + PAD;
    let panels_w: usize = scaled.iter().map(|(_, i)| i.cols() + PAD).sum::<usize>() + PAD;
    let width = panels_w.max(200);
    let rows = legend_rows(legend, width);
    let row_h = SWATCH.max(GLYPH_H * LEGEND_SCALE) + PAD;
    let legend_h = if rows.is_empty() {
        0
    } else {
        rows.len() * row_h + PAD
    };
    let total_h = PAD + title_h + height + PAD + legend_h;
    let mut out = RgbImage::filled(width, total_h, BACKGROUND);
    let mut x = PAD;
    for (title, img) in &scaled {
        font::draw_text(&mut out, x, PAD, title, TITLE_SCALE, TEXT);
        out.blit(img, x, PAD + title_h);
        x += img.cols() + PAD;
    }
    let mut y = PAD + title_h + height + PAD;
    for row in rows {
        let mut x = PAD;
        for entry in row {
            out.fill_rect(x, y, SWATCH, SWATCH, entry.colour);
            font::draw_text(&mut out, x + SWATCH + 4, y, &entry.name, LEGEND_SCALE, TEXT);
            x += entry_width(entry);
        }
        y += row_h;
    }
    out
}

fn entry_width(e: &LegendEntry) -> usize {
    SWATCH + 4 + font::text_width(&e.name, LEGEND_SCALE) + 3 * PAD
}

fn legend_rows(legend: &[LegendEntry], width: usize) -> Vec<Vec<&LegendEntry>> {
    let mut rows: Vec<Vec<&LegendEntry>> = Vec::new();
    let mut used = width;
    for e in legend {
        let w = entry_width(e);
        if used + w > width {
            rows.push(Vec::new());
            used = PAD;
        }
        rows.last_mut().expect("a row").push(e);
        used += w;
    }
    rows
}
