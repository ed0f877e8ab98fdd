//! Colours and names of the values of a voxel grid. Value 0 (empty) and 255 (ignore) are never
//! drawn.

use crate::labels;

/// Colours and names by grid value.
#[derive(Clone, Debug)]
pub struct Palette {
    colours: Vec<[u8; 3]>,
    names: Vec<&'static str>,
}

/// Colour of values the palette does not know.
pub const UNKNOWN: [u8; 3] = [128, 128, 128];

impl Palette {
    /// SemanticKITTI class indices with the official colours (yaml BGR converted to RGB).
    pub fn semantic_kitti() -> Palette {
        Palette {
            colours: labels::CLASS_COLORS_RGB.to_vec(),
            names: labels::CLASS_NAMES.to_vec(),
        }
    }

    /// Occupancy grids (`.bin`): 1 = occupied, drawn light grey.
    pub fn occupancy() -> Palette {
        Palette {
            colours: vec![[0, 0, 0], [200, 200, 200]],
            names: vec!["empty", "occupied"],
        }
    }

    /// Whether a value is drawn (neither empty nor ignore).
    pub fn is_drawn(value: u8) -> bool {
        value != labels::EMPTY && value != labels::IGNORE
    }

    /// Colour of a value.
    pub fn colour(&self, value: u8) -> [u8; 3] {
        self.colours.get(value as usize).copied().unwrap_or(UNKNOWN)
    }

    /// Name of a value.
    pub fn name(&self, value: u8) -> &'static str {
        self.names.get(value as usize).copied().unwrap_or("unknown")
    }
}

/// Multiplies a colour by `f` (clamped).
pub fn scale(c: [u8; 3], f: f64) -> [u8; 3] {
    c.map(|v| (f64::from(v) * f).round().clamp(0.0, 255.0) as u8)
}
