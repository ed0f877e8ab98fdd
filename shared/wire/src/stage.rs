//! The pipeline's stages, as stable indices into the header's timing arrays.

/// Number of stages, the length of the per-stage arrays in [`FrameHeader`](crate::FrameHeader).
pub const STAGE_COUNT: usize = 4;

/// One stage process of the pipeline, in data-flow order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u32)]
pub enum Stage {
    /// Reads frames and publishes normalised images.
    Ingest = 0,
    /// Image -> coarse label grid.
    Coarse = 1,
    /// Coarse labels -> refined latent.
    Refine = 2,
    /// Latent -> refined labels on the output service.
    Decode = 3,
}

impl Stage {
    /// All stages in data-flow order.
    pub const ALL: [Stage; STAGE_COUNT] =
        [Stage::Ingest, Stage::Coarse, Stage::Refine, Stage::Decode];

    /// Index into the per-stage header arrays.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Lower-case name, as used on the command line, in config and in node names.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Ingest => "ingest",
            Stage::Coarse => "coarse",
            Stage::Refine => "refine",
            Stage::Decode => "decode",
        }
    }

    /// The stage with this name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The stage for a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }
}

impl core::fmt::Display for Stage {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_codes_round_trip() {
        for (i, s) in Stage::ALL.into_iter().enumerate() {
            assert_eq!(s.index(), i);
            assert_eq!(Stage::from_name(s.name()), Some(s));
            assert_eq!(Stage::from_code(i as u32), Some(s));
        }
        assert_eq!(Stage::from_name("supervisor"), None);
        assert_eq!(Stage::from_code(4), None);
    }
}
