//! Memory-mapped safetensors weight files, validated against a config.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use half::{bf16, f16};
use memmap2::Mmap;
use safetensors::{Dtype, SafeTensors};

use crate::config::ModelConfig;
use crate::error::{TensorProblem, WeightsError};
use crate::weights::spec::expected_tensors;

/// Element type of a stored tensor (the three the loader accepts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StoredDtype {
    /// IEEE f32.
    F32,
    /// bfloat16.
    Bf16,
    /// IEEE f16.
    F16,
}

impl StoredDtype {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            Self::F32 => 4,
            Self::Bf16 | Self::F16 => 2,
        }
    }

    fn from_safetensors(dtype: Dtype) -> Option<Self> {
        match dtype {
            Dtype::F32 => Some(Self::F32),
            Dtype::BF16 => Some(Self::Bf16),
            Dtype::F16 => Some(Self::F16),
            _ => None,
        }
    }
}

/// A borrowed view of one stored tensor.
#[derive(Debug, Clone, Copy)]
pub struct TensorRef<'a> {
    /// Stored element type.
    pub dtype: StoredDtype,
    /// Shape.
    pub shape: &'a [usize],
    /// Raw little-endian bytes (`numel * dtype.size()`), possibly unaligned.
    pub bytes: &'a [u8],
}

impl TensorRef<'_> {
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.bytes.len() / self.dtype.size()
    }

    /// Element `i` widened to f32 (exact for all three dtypes).
    pub fn get_f32(&self, i: usize) -> f32 {
        let n = self.dtype.size();
        let b = &self.bytes[i * n..(i + 1) * n];
        match self.dtype {
            StoredDtype::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            StoredDtype::Bf16 => bf16::from_bits(u16::from_le_bytes([b[0], b[1]])).to_f32(),
            StoredDtype::F16 => f16::from_bits(u16::from_le_bytes([b[0], b[1]])).to_f32(),
        }
    }

    /// Appends every element, widened to f32, to `out` (cleared first).
    pub fn to_f32_into(&self, out: &mut Vec<f32>) {
        out.clear();
        out.extend((0..self.numel()).map(|i| self.get_f32(i)));
    }

    /// Every element widened to f32.
    pub fn to_f32_vec(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.numel());
        self.to_f32_into(&mut out);
        out
    }
}

#[derive(Debug)]
struct Entry {
    dtype: Option<StoredDtype>,
    dtype_name: String,
    shape: Vec<usize>,
    start: usize,
    end: usize,
}

/// A memory-mapped safetensors file whose structure (header, offsets) has been checked.
#[derive(Debug)]
pub struct WeightFile {
    path: PathBuf,
    map: Mmap,
    entries: HashMap<String, Entry>,
    metadata: HashMap<String, String>,
}

impl WeightFile {
    /// Maps `path` and parses its header; truncated or corrupt files give
    /// [`WeightsError::Corrupt`].
    pub fn open(path: &Path) -> Result<Self, WeightsError> {
        let open_err = |source| WeightsError::Open {
            path: path.to_owned(),
            source,
        };
        let file = std::fs::File::open(path).map_err(open_err)?;
        // SAFETY: the map is read-only and lives as long as `WeightFile`; the file is a weight
        // file the process does not write. A concurrent truncation by another process is the one
        // hazard memory maps cannot exclude, as for every mmap-based loader.
        let map = unsafe { Mmap::map(&file) }.map_err(open_err)?;
        let corrupt = |reason: String| WeightsError::Corrupt {
            path: path.to_owned(),
            size: map.len(),
            reason,
        };
        let (header_len, meta) =
            SafeTensors::read_metadata(&map).map_err(|e| corrupt(e.to_string()))?;
        let base = 8 + header_len;
        let mut entries = HashMap::new();
        for (name, info) in meta.tensors() {
            let (start, end) = (base + info.data_offsets.0, base + info.data_offsets.1);
            if end > map.len() || start > end {
                return Err(corrupt(format!(
                    "tensor `{name}` points past the end of the file"
                )));
            }
            let dtype = StoredDtype::from_safetensors(info.dtype);
            let entry = Entry {
                dtype,
                dtype_name: format!("{:?}", info.dtype),
                shape: info.shape.clone(),
                start,
                end,
            };
            entries.insert(name, entry);
        }
        let metadata = meta.metadata().clone().unwrap_or_default();
        Ok(Self {
            path: path.to_owned(),
            map,
            entries,
            metadata,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The `__metadata__` map of the header.
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// Names of all tensors in the file, sorted.
    pub fn names(&self) -> Vec<&str> {
        let mut names: Vec<&str> = self.entries.keys().map(String::as_str).collect();
        names.sort_unstable();
        names
    }

    /// One tensor, if present with an accepted dtype.
    pub fn tensor(&self, name: &str) -> Result<TensorRef<'_>, WeightsError> {
        let missing = || WeightsError::NoSuchTensor {
            path: self.path.clone(),
            name: name.to_owned(),
        };
        let entry = self.entries.get(name).ok_or_else(missing)?;
        let dtype = entry.dtype.ok_or_else(missing)?;
        Ok(TensorRef {
            dtype,
            shape: &entry.shape,
            bytes: &self.map[entry.start..entry.end],
        })
    }

    /// Checks every tensor against `cfg` (present, shape, dtype, finite, nothing extra) and
    /// reports all problems at once.
    pub fn validate(&self, cfg: &ModelConfig) -> Result<(), WeightsError> {
        let mut problems = Vec::new();
        let specs = expected_tensors(cfg);
        for spec in &specs {
            let Some(entry) = self.entries.get(&spec.name) else {
                problems.push(TensorProblem::Missing {
                    name: spec.name.clone(),
                    expected: spec.shape.clone(),
                });
                continue;
            };
            if entry.shape != spec.shape {
                problems.push(TensorProblem::Shape {
                    name: spec.name.clone(),
                    expected: spec.shape.clone(),
                    found: entry.shape.clone(),
                });
            }
            let Some(dtype) = entry.dtype else {
                problems.push(TensorProblem::Dtype {
                    name: spec.name.clone(),
                    found: entry.dtype_name.clone(),
                });
                continue;
            };
            let view = TensorRef {
                dtype,
                shape: &entry.shape,
                bytes: &self.map[entry.start..entry.end],
            };
            if let Some((count, first)) = non_finite(&view) {
                problems.push(TensorProblem::NonFinite {
                    name: spec.name.clone(),
                    count,
                    first,
                });
            }
        }
        let expected: std::collections::HashSet<&str> =
            specs.iter().map(|s| s.name.as_str()).collect();
        for name in self.names() {
            if !expected.contains(name) {
                let found = self.entries[name].shape.clone();
                problems.push(TensorProblem::Unexpected {
                    name: name.to_owned(),
                    found,
                });
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(WeightsError::Mismatch {
                path: self.path.clone(),
                config: cfg.name.clone(),
                problems,
            })
        }
    }

    /// Opens and validates in one call.
    pub fn open_validated(path: &Path, cfg: &ModelConfig) -> Result<Self, WeightsError> {
        let file = Self::open(path)?;
        file.validate(cfg)?;
        Ok(file)
    }
}

/// Count and first index of the non-finite elements, if any.
fn non_finite(view: &TensorRef<'_>) -> Option<(usize, usize)> {
    let mut count = 0;
    let mut first = usize::MAX;
    for i in 0..view.numel() {
        if !view.get_f32(i).is_finite() {
            count += 1;
            first = first.min(i);
        }
    }
    (count > 0).then_some((count, first))
}
