//! Element types a tensor can hold.

use half::{bf16, f16};

/// The element type of a tensor, as stored in weights files and wire headers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    /// IEEE 754 single precision.
    F32,
    /// bfloat16 (8-bit exponent, 7-bit mantissa): the fast compute format on AVX-512 BF16.
    Bf16,
    /// IEEE 754 half precision: a storage format on CPUs without AVX512-FP16.
    F16,
    /// Unsigned byte: class-index label grids.
    U8,
    /// Unsigned 16-bit: original SemanticKITTI label ids.
    U16,
}

impl DType {
    /// Size of one element in bytes.
    pub const fn size(self) -> usize {
        match self {
            DType::F32 => 4,
            DType::Bf16 | DType::F16 | DType::U16 => 2,
            DType::U8 => 1,
        }
    }

    /// Lower-case name, e.g. `"bf16"`.
    pub const fn name(self) -> &'static str {
        match self {
            DType::F32 => "f32",
            DType::Bf16 => "bf16",
            DType::F16 => "f16",
            DType::U8 => "u8",
            DType::U16 => "u16",
        }
    }
}

impl std::fmt::Display for DType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A plain-old-data element type with a [`DType`] tag.
pub trait Element: bytemuck::Pod + Default + PartialEq + std::fmt::Debug + Send + Sync {
    /// The tag of this type.
    const DTYPE: DType;
}

impl Element for f32 {
    const DTYPE: DType = DType::F32;
}
impl Element for bf16 {
    const DTYPE: DType = DType::Bf16;
}
impl Element for f16 {
    const DTYPE: DType = DType::F16;
}
impl Element for u8 {
    const DTYPE: DType = DType::U8;
}
impl Element for u16 {
    const DTYPE: DType = DType::U16;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_match_the_rust_types() {
        assert_eq!(DType::F32.size(), size_of::<f32>());
        assert_eq!(DType::Bf16.size(), size_of::<bf16>());
        assert_eq!(DType::F16.size(), size_of::<f16>());
        assert_eq!(DType::U8.size(), size_of::<u8>());
        assert_eq!(DType::U16.size(), size_of::<u16>());
        assert_eq!(<bf16 as Element>::DTYPE.name(), "bf16");
    }
}
