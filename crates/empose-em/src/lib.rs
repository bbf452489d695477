//! EM tracking physics for empose (paper Sec. 3): a 3-axis emitter worn on the
//! body, its three dipole fields (Eq. 1), the 3x3 voltages induced in a 3-coil
//! sensor (Eq. 2), and the inverse: the 6-DoF sensor pose from those voltages by
//! Levenberg-Marquardt with the analytic Jacobian, with the dipole's p / -p
//! ambiguity resolved by continuity or a body-worn prior, and reported otherwise.
#![forbid(unsafe_code)]

pub mod accuracy;
pub mod field;
pub mod simulate;
pub mod solve;

pub use field::{coupling, dipole_field, Profile};
pub use simulate::{simulate, EmConfig, Simulated};
pub use solve::{solve, Hemisphere, Solution, SolveError, SolveHint};
