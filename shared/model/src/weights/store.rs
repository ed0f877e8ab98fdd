//! Writing f32 tensors to a safetensors file in f32, bf16 or f16.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use half::{bf16, f16};

use crate::error::WeightsError;
use crate::weights::load::StoredDtype;

/// A named f32 tensor to be written.
#[derive(Debug, Clone, PartialEq)]
pub struct OwnedTensor {
    /// State-dict key.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// Encodes `data` as little-endian bytes of `dtype` (round to nearest even).
pub fn encode(data: &[f32], dtype: StoredDtype) -> Vec<u8> {
    match dtype {
        StoredDtype::F32 => data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        StoredDtype::Bf16 => data
            .iter()
            .flat_map(|&v| bf16::from_f32(v).to_le_bytes())
            .collect(),
        StoredDtype::F16 => data
            .iter()
            .flat_map(|&v| f16::from_f32(v).to_le_bytes())
            .collect(),
    }
}

/// Writes `tensors` to `path` with `metadata` in the header, byte-for-byte reproducibly: the
/// header lists the tensors in name order and the metadata in key order (the safetensors
/// format leaves both orders free; its own writer takes a `HashMap`'s random one), padded with
/// spaces to 8 bytes as the format asks. The file is written to a temporary name beside `path`
/// and renamed, so a failed write never leaves a partial weights file.
pub fn write_safetensors(
    path: &Path,
    tensors: &[OwnedTensor],
    dtype: StoredDtype,
    metadata: HashMap<String, String>,
) -> Result<(), WeightsError> {
    let write_err = |reason: String| WeightsError::Write {
        path: path.to_owned(),
        reason,
    };
    let st_dtype = match dtype {
        StoredDtype::F32 => "F32",
        StoredDtype::Bf16 => "BF16",
        StoredDtype::F16 => "F16",
    };
    let mut order: Vec<&OwnedTensor> = tensors.iter().collect();
    order.sort_by(|a, b| a.name.cmp(&b.name));
    if let Some(pair) = order.windows(2).find(|w| w[0].name == w[1].name) {
        return Err(write_err(format!("tensor `{}` given twice", pair[0].name)));
    }
    let mut header = serde_json::Map::new();
    let meta: BTreeMap<String, String> = metadata.into_iter().collect();
    header.insert("__metadata__".to_owned(), serde_json::json!(meta));
    let mut data = Vec::new();
    for t in order {
        if t.shape.iter().product::<usize>() != t.data.len() {
            return Err(write_err(format!(
                "tensor `{}`: shape {:?} holds {} values, given {}",
                t.name,
                t.shape,
                t.shape.iter().product::<usize>(),
                t.data.len()
            )));
        }
        let start = data.len();
        data.extend_from_slice(&encode(&t.data, dtype));
        header.insert(
            t.name.clone(),
            serde_json::json!({"dtype": st_dtype, "shape": t.shape, "data_offsets": [start, data.len()]}),
        );
    }
    let mut json = serde_json::to_vec(&serde_json::Value::Object(header))
        .map_err(|e| write_err(format!("header: {e}")))?;
    json.resize(json.len().next_multiple_of(8), b' ');
    let mut bytes = Vec::with_capacity(8 + json.len() + data.len());
    bytes.extend_from_slice(&(json.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&json);
    bytes.extend_from_slice(&data);
    // Unique per call (process id + counter): two threads writing one path never share it.
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let tmp = path.with_file_name(format!(
        ".{}.tmp-{}-{}",
        path.file_name()
            .map(|n| n.to_string_lossy())
            .unwrap_or_default(),
        std::process::id(),
        WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    let written = std::fs::write(&tmp, &bytes).and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(write_err(e.to_string()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::load::WeightFile;

    fn sample() -> Vec<OwnedTensor> {
        vec![
            OwnedTensor {
                name: "b.weight".into(),
                shape: vec![2, 3],
                data: vec![1.0, -2.5, 3.25, 0.0, 1e-3, 7.0],
            },
            OwnedTensor {
                name: "a.bias".into(),
                shape: vec![3],
                data: vec![0.5, -0.5, 2.0],
            },
        ]
    }

    #[test]
    fn the_same_tensors_and_metadata_give_the_same_bytes_that_safetensors_reads_back() {
        let dir = std::env::temp_dir().join(format!("flowssc-store-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let meta: HashMap<String, String> = (0..12)
            .map(|i| (format!("key-{i}"), format!("value {i}")))
            .collect();
        for dtype in [StoredDtype::F32, StoredDtype::Bf16, StoredDtype::F16] {
            let (a, b) = (dir.join("a.safetensors"), dir.join("b.safetensors"));
            write_safetensors(&a, &sample(), dtype, meta.clone()).unwrap();
            write_safetensors(&b, &sample(), dtype, meta.clone()).unwrap();
            let bytes = std::fs::read(&a).unwrap();
            assert_eq!(bytes, std::fs::read(&b).unwrap());
            let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
            assert_eq!(header_len % 8, 0);
            // The community reader agrees on every tensor and the metadata.
            let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
            let (_, parsed) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
            assert_eq!(parsed.metadata().clone().unwrap(), meta);
            let file = WeightFile::open(&a).unwrap();
            for t in sample() {
                let view = st.tensor(&t.name).unwrap();
                assert_eq!(view.shape(), t.shape.as_slice());
                assert_eq!(view.data(), encode(&t.data, dtype).as_slice());
                assert_eq!(file.tensor(&t.name).unwrap().bytes, view.data());
            }
        }
        let twice = [sample(), sample()].concat();
        let err = write_safetensors(&dir.join("c.safetensors"), &twice, StoredDtype::F32, meta);
        assert!(err.unwrap_err().to_string().contains("given twice"));
        assert!(!dir.join("c.safetensors").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
