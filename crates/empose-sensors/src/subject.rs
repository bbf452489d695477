//! Subjects: how one person wears the sensors (Eq. 4 offsets) — per sensor a
//! Gaussian over the translation off the skin and a mounting rotation, as in the
//! EM-POSE offsets files — in a human-editable TOML file, a generator of plausible
//! random subjects, and per-sequence sampling as in the authors' training.

use std::path::Path;

use empose_body::{rotation, Mat3, Vec3};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::{SensorError, SensorOffset};

/// One sensor's offsets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubjectSensor {
    /// Sensor name (matches the placement table).
    pub name: String,
    /// Mean translation t_off in the skin frame (x, y along the skin, z out), metres.
    pub translation_mean: [f64; 3],
    /// Covariance of the translation, m^2 (row-major 3x3).
    pub translation_cov: [[f64; 3]; 3],
    /// Mounting rotation R_off as axis-angle, radians.
    pub rotation: [f64; 3],
}

/// A subject: offsets for each sensor worn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Subject {
    /// Free-form name.
    pub name: String,
    /// Per-sensor offsets.
    #[serde(rename = "sensor")]
    pub sensors: Vec<SubjectSensor>,
}

impl Subject {
    /// Parses a subject file; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, SensorError> {
        let s: Self = toml::from_str(text)
            .map_err(|e| SensorError::Placement { origin: origin.into(), message: e.to_string() })?;
        for sensor in &s.sensors {
            let values = sensor.translation_mean.iter().chain(sensor.translation_cov.iter().flatten());
            if let Some(v) = values.chain(&sensor.rotation).find(|v| !v.is_finite() || v.abs() > 10.0) {
                return Err(SensorError::Sensor {
                    name: sensor.name.clone(),
                    message: format!("{origin}: {v} is not an offset (metres or radians, finite, at most 10)"),
                });
            }
            let cov = Mat3::from_fn(|r, c| sensor.translation_cov[r][c]);
            if cov.cholesky().is_none() && cov != Mat3::zeros() {
                return Err(SensorError::Sensor {
                    name: sensor.name.clone(),
                    message: format!("{origin}: translation_cov is not positive definite"),
                });
            }
        }
        Ok(s)
    }

    /// Reads a subject file.
    pub fn from_file(path: &Path) -> Result<Self, SensorError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| SensorError::Placement { origin: origin.clone(), message: e.to_string() })?;
        Self::parse(&text, &origin)
    }

    /// TOML text of the subject.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// A plausible random subject for sensors `names`: each sensor 1-3 cm off the
    /// skin, up to ~1 cm along it, +-2 mm of slack, mounted at any rotation.
    pub fn random(names: &[String], rng: &mut impl Rng) -> Self {
        let mut n = || -> f64 { StandardNormal.sample(rng) };
        let sensors = names
            .iter()
            .map(|name| {
                let t = [0.005 * n(), 0.005 * n(), 0.01 + 0.02 * (0.5 + 0.5 * n().tanh())];
                let slack = 0.002f64 * 0.002;
                // Uniform rotation: a normalised 4D Gaussian as a quaternion.
                let q = nalgebra::Quaternion::new(n(), n(), n(), n());
                let r = nalgebra::UnitQuaternion::from_quaternion(q).scaled_axis();
                SubjectSensor {
                    name: name.clone(),
                    translation_mean: t,
                    translation_cov: [[slack, 0.0, 0.0], [0.0, slack, 0.0], [0.0, 0.0, slack]],
                    rotation: [r.x, r.y, r.z],
                }
            })
            .collect();
        Self { name: "random".into(), sensors }
    }

    fn find(&self, name: &str) -> Result<&SubjectSensor, SensorError> {
        self.sensors.iter().find(|s| s.name == name).ok_or_else(|| SensorError::Sensor {
            name: name.into(),
            message: format!("not in subject '{}'", self.name),
        })
    }

    /// The mean offsets for sensors `names` (what a model reconstructs with).
    pub fn mean_offsets(&self, names: &[String]) -> Result<Vec<SensorOffset>, SensorError> {
        names
            .iter()
            .map(|n| {
                let s = self.find(n)?;
                Ok(SensorOffset {
                    translation: Vec3::from(s.translation_mean),
                    rotation: rotation::exp(&Vec3::from(s.rotation)),
                })
            })
            .collect()
    }

    /// Offsets for one sequence: translations drawn from each Gaussian.
    pub fn sample_offsets(&self, names: &[String], rng: &mut impl Rng) -> Result<Vec<SensorOffset>, SensorError> {
        let mean = self.mean_offsets(names)?;
        names
            .iter()
            .zip(mean)
            .map(|(n, m)| {
                let s = self.find(n)?;
                let cov = Mat3::from_fn(|r, c| s.translation_cov[r][c]);
                let l = cov.cholesky().map(|c| c.l()).unwrap_or_else(Mat3::zeros);
                let z = Vec3::from_fn(|_, _| StandardNormal.sample(rng));
                Ok(SensorOffset { translation: m.translation + l * z, ..m })
            })
            .collect()
    }
}
