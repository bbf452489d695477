//! Named f32 tensors from a safetensors file.

use std::collections::HashMap;
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

/// An error reading weights, naming the file and tensor.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The file could not be read.
    #[error("{path}: {message}")]
    File { path: String, message: String },
    /// A tensor is missing.
    #[error("{path}: missing tensor '{name}'")]
    Missing { path: String, name: String },
    /// A tensor has the wrong shape or dtype.
    #[error("{path}: tensor '{name}' has shape {found:?}, expected {expected:?}")]
    Shape { path: String, name: String, found: Vec<usize>, expected: Vec<usize> },
}

/// The f32 tensors of one weights file.
pub struct Weights {
    path: String,
    tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
    /// Whether every float tensor was stored as f16.
    half: bool,
}

impl Weights {
    /// Reads every float tensor of a safetensors file (f32 or f16 stored).
    pub fn read(path: &Path) -> Result<Self, WeightsError> {
        let name = path.display().to_string();
        let bytes =
            std::fs::read(path).map_err(|e| WeightsError::File { path: name.clone(), message: e.to_string() })?;
        Self::from_bytes(&name, &bytes)
    }

    /// Parses safetensors bytes; `name` stands for the file in errors.
    pub fn from_bytes(name: &str, bytes: &[u8]) -> Result<Self, WeightsError> {
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| WeightsError::File { path: name.into(), message: e.to_string() })?;
        let mut tensors = HashMap::new();
        let mut half = true;
        for (key, view) in st.tensors() {
            half &= view.dtype() == Dtype::F16;
            let data = view.data();
            let values: Vec<f32> = match view.dtype() {
                Dtype::F32 => data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
                Dtype::F16 => data.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
                Dtype::F64 => {
                    data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32).collect()
                }
                _ => continue,
            };
            tensors.insert(key, (view.shape().to_vec(), values));
        }
        let half = half && !tensors.is_empty();
        Ok(Self { path: name.into(), tensors, half })
    }

    /// Tensor `name`, checked against `shape`.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<&[f32], WeightsError> {
        let (found, data) = self
            .tensors
            .get(name)
            .ok_or_else(|| WeightsError::Missing { path: self.path.clone(), name: name.into() })?;
        if found != shape {
            return Err(WeightsError::Shape {
                path: self.path.clone(),
                name: name.into(),
                found: found.clone(),
                expected: shape.to_vec(),
            });
        }
        Ok(data)
    }

    /// Whether the file stores its tensors as f16 (the layers then keep f16
    /// matrices: half the memory traffic, no precision the file had is lost).
    pub fn is_half(&self) -> bool {
        self.half
    }

    /// The file the weights came from.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Shape of tensor `name`, if present.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.tensors.get(name).map(|(s, _)| s.as_slice())
    }
}
