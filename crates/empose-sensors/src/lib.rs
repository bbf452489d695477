//! Virtual EM sensors on the body model: placement tables, the sensor frame read
//! off the posed mesh (paper Eq. 3: vertex position, vertex normal and a fixed
//! edge), subject offsets (Eq. 4), and the reconstruction loss L_r (Eq. 6) with its
//! analytic gradient w.r.t. pose and shape through only the vertices the sensors
//! need. It knows the body model but nothing about networks or EM physics.
#![forbid(unsafe_code)]

pub mod calibrate;
pub mod loss;
pub mod placement;
pub mod rate;
pub mod recording;
pub mod rig;
pub mod subject;

pub use loss::{LossConfig, Norm, Objective};
pub use placement::{EmitterSpec, Placement, SensorSpec, PRESET_12, PRESET_6};
pub use recording::{GroundTruth, JointCountMismatch, Recording, SubjectOffsets};
pub use rig::{RigState, SensorRig};
pub use subject::{Subject, SubjectSensor};

use empose_body::{Mat3, Vec3};

/// A 6-DoF sensor pose m_s = (p_s, R_s); the columns of `rotation` are the
/// sensor's x, y, z axes in the body-model frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorReading {
    /// Position p_s in metres.
    pub position: Vec3,
    /// Orientation R_s.
    pub rotation: Mat3,
}

impl SensorReading {
    /// What stands in for a missing reading (its presence flag says it is missing).
    pub fn absent() -> Self {
        Self { position: Vec3::zeros(), rotation: Mat3::identity() }
    }
}

/// How one subject wears one sensor (Eq. 4): a translation t_off in the skin
/// frame and a mounting rotation R_off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorOffset {
    /// t_off, metres, in the sensor's skin frame.
    pub translation: Vec3,
    /// R_off.
    pub rotation: Mat3,
}

impl Default for SensorOffset {
    fn default() -> Self {
        Self { translation: Vec3::zeros(), rotation: Mat3::identity() }
    }
}

impl SensorOffset {
    /// Eq. 4: `R_v = R~ R_off`, `p_v = p~ + R~ t_off`.
    pub fn apply(&self, skin: &SensorReading) -> SensorReading {
        SensorReading {
            position: skin.position + skin.rotation * self.translation,
            rotation: skin.rotation * self.rotation,
        }
    }

    /// The inverse of Eq. 4: the skin pose `(R~, p~)` under a reading `(R_v, p_v)`,
    /// `R~ = R_v R_off^T`, `p~ = p_v - R~ t_off`.
    pub fn remove(&self, reading: &SensorReading) -> SensorReading {
        let skin = reading.rotation * self.rotation.transpose();
        SensorReading { position: reading.position - skin * self.translation, rotation: skin }
    }
}

/// An error binding sensors to a body model.
#[derive(Debug, thiserror::Error)]
pub enum SensorError {
    /// The placement table could not be read or parsed.
    #[error("{origin}: {message}")]
    Placement { origin: String, message: String },
    /// One sensor entry is wrong.
    #[error("sensor '{name}': {message}")]
    Sensor { name: String, message: String },
    /// The table was made for another body model.
    #[error("placement table is for body model '{table}', but the model is '{model}'")]
    Mismatch { table: String, model: String },
}
