//! The emitter's magnetic dipole fields (paper Eq. 1) and the induced sensor
//! voltages (Eq. 2), as amplitudes (the e^{-j omega t} carrier is demodulated).

use empose_math::{Mat3, Vec3};
use serde::Deserialize;

/// mu_0 / (4 pi), in T m / A.
pub const MU0_OVER_4PI: f64 = 1e-7;

/// Physical parameters of an emitter and its sensors.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Profile {
    /// Magnetic moment |M_k| of each emitter coil, A m^2.
    pub moments: [f64; 3],
    /// Drive frequency of each emitter coil, Hz (frequency multiplexing).
    pub frequencies_hz: [f64; 3],
    /// Sensor coil turns times area n_a, m^2.
    pub sensor_turns_area: f64,
    /// Receiver gain per sensor coil (amplifier), dimensionless.
    pub gains: [f64; 3],
}

impl Default for Profile {
    /// A small body-worn emitter: 0.05 A m^2 coils at 20, 25 and 30 kHz, sensor
    /// coils of 200 turns x 20 mm^2, unit gains.
    fn default() -> Self {
        Self {
            moments: [0.05; 3],
            frequencies_hz: [20e3, 25e3, 30e3],
            sensor_turns_area: 200.0 * 20e-6,
            gains: [1.0; 3],
        }
    }
}

/// Eq. 1: the field at `p` (metres, emitter frame) of a dipole with moment `m`.
pub fn dipole_field(p: &Vec3, m: &Vec3) -> Vec3 {
    let r2 = p.norm_squared();
    let r = r2.sqrt();
    (p * (3.0 * m.dot(p)) / (r2 * r2 * r) - m / (r2 * r)) * MU0_OVER_4PI
}

/// The coupling matrix A(p) = (mu_0 / 4 pi) (3 p^ p^T - I) / |p|^3: column k is the
/// field of a unit moment along emitter axis k. Symmetric, and even in p.
pub fn coupling(p: &Vec3) -> Mat3 {
    let r2 = p.norm_squared();
    let r = r2.sqrt();
    (p * p.transpose() * (3.0 / r2) - Mat3::identity()) * (MU0_OVER_4PI / (r2 * r))
}

impl Profile {
    /// Per emitter coil k: omega_k n_a |M_k|, the factor between field and voltage.
    pub fn emitter_scale(&self) -> Vec3 {
        Vec3::from_fn(|k, _| {
            2.0 * std::f64::consts::PI * self.frequencies_hz[k] * self.sensor_turns_area * self.moments[k]
        })
    }

    /// Eq. 2: the 3x3 voltage amplitudes V_kl (emitter coil k, sensor coil l) of a
    /// sensor at `p` with orientation `r` (columns = its coil axes), emitter frame:
    /// `V = diag(s) A(p) R diag(g)`.
    pub fn voltages(&self, p: &Vec3, r: &Mat3) -> Mat3 {
        Mat3::from_diagonal(&self.emitter_scale()) * coupling(p) * r * Mat3::from_diagonal(&Vec3::from(self.gains))
    }
}
