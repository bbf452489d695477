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
    /// A tensor is stored in a type that is not a float.
    #[error("{path}: tensor '{name}' has dtype {found}, expected F32, F16 or F64")]
    DType { path: String, name: String, found: String },
    /// A tensor holds NaN or infinity.
    #[error("{path}: tensor '{name}' holds a non-finite value at flat index {index}")]
    NonFinite { path: String, name: String, index: usize },
}

/// The f32 tensors of one weights file.
pub struct Weights {
    path: String,
    tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
    /// Tensors of other dtypes, by name: named in errors if asked for.
    other: HashMap<String, String>,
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
        let mut other = HashMap::new();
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
                dtype => {
                    other.insert(key, format!("{dtype:?}"));
                    continue;
                }
            };
            if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                return Err(WeightsError::NonFinite { path: name.into(), name: key, index });
            }
            tensors.insert(key, (view.shape().to_vec(), values));
        }
        let half = half && !tensors.is_empty();
        Ok(Self { path: name.into(), tensors, other, half })
    }

    /// Tensor `name`, checked against `shape`.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<&[f32], WeightsError> {
        let (found, data) = self.tensors.get(name).ok_or_else(|| match self.other.get(name) {
            Some(dtype) => WeightsError::DType { path: self.path.clone(), name: name.into(), found: dtype.clone() },
            None => WeightsError::Missing { path: self.path.clone(), name: name.into() },
        })?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use safetensors::tensor::TensorView;

    fn file(tensors: &[(&str, Dtype, Vec<u8>, Vec<usize>)]) -> Vec<u8> {
        let views: Vec<(&str, TensorView)> = tensors
            .iter()
            .map(|(n, d, bytes, shape)| (*n, TensorView::new(*d, shape.clone(), bytes).unwrap()))
            .collect();
        safetensors::serialize(views, None).unwrap()
    }

    #[test]
    fn non_float_and_non_finite_tensors_are_named() {
        let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let bytes = file(&[("w", Dtype::F32, f32s(&[1.0, 2.0]), vec![2]), ("steps", Dtype::I64, vec![0; 8], vec![1])]);
        let w = Weights::from_bytes("m.safetensors", &bytes).unwrap();
        assert_eq!(w.get("w", &[2]).unwrap(), &[1.0, 2.0]);
        let err = w.get("steps", &[1]).unwrap_err().to_string();
        assert_eq!(err, "m.safetensors: tensor 'steps' has dtype I64, expected F32, F16 or F64");
        assert!(w.get("absent", &[1]).unwrap_err().to_string().contains("missing tensor 'absent'"));
        let nan = file(&[("w", Dtype::F32, f32s(&[1.0, f32::NAN]), vec![2])]);
        let err = Weights::from_bytes("m.safetensors", &nan).err().unwrap().to_string();
        assert_eq!(err, "m.safetensors: tensor 'w' holds a non-finite value at flat index 1");
    }
}
