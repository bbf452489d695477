//! The EM tracking simulator: clean virtual sensors in, a recording out, through
//! the physics rather than additive pose noise. Per sample at the tracker's rate
//! (120 Hz, jittered timestamps): each sensor's pose relative to the body-worn
//! emitter, its voltages (Eq. 2) plus an optional metal object's induced field,
//! white voltage noise at a set SNR, packet-loss bursts, then the 6-DoF solver;
//! the solved poses are mapped back to the world and resampled to the output rate.
//! Every fault lands in the mask and the flags; nothing becomes NaN silently.

use empose_math::{rotation, Mat3, Vec3};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde::Deserialize;

use empose_sensors::SensorReading;

use crate::field::{coupling, dipole_field, Profile};
use crate::solve::{solve, Hemisphere, SolveHint};

/// Flag bits per sample.
pub mod flags {
    /// The packet was lost.
    pub const DROPPED: u8 = 1;
    /// Farther from the emitter than the tracker's range.
    pub const OUT_OF_RANGE: u8 = 2;
    /// The solver found no pose.
    pub const SOLVE_FAILED: u8 = 4;
    /// The hemisphere could not be decided.
    pub const AMBIGUOUS: u8 = 8;
    /// Inside the calibrated range but near a metal object's influence.
    pub const DISTORTED: u8 = 16;
}

/// Highest tracker rate a profile may declare, Hz (commercial EM trackers: 30-960 Hz).
pub const MAX_RATE_HZ: f64 = 2000.0;

/// Noise, faults and timing of the simulated tracker (TOML `[noise]` etc.).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmConfig {
    /// Emitter and sensor coil parameters.
    pub profile: Profile,
    /// Voltage SNR in dB of a sensor at `reference_distance_m`: the receiver's
    /// noise floor, the same everywhere, so errors grow steeply (~ distance^4)
    /// where the signal falls towards it.
    pub snr_db: f64,
    /// Noise proportional to each voltage (calibration and model error, e.g. the
    /// piece-wise linear field model of the paper's hardware), as a fraction.
    pub relative_noise: f64,
    /// Distance at which `snr_db` holds, metres.
    pub reference_distance_m: f64,
    /// Beyond this distance the tracker reports the sensor out of range.
    pub max_range_m: f64,
    /// Probability per sample that a packet-loss burst starts.
    pub burst_start_prob: f64,
    /// Mean burst length, samples.
    pub mean_burst_len: f64,
    /// Tracker sample rate, Hz.
    pub rate_hz: f64,
    /// Timestamp jitter (standard deviation), milliseconds.
    pub jitter_ms: f64,
    /// A conductive object: position in the emitter frame, metres (none if absent).
    pub metal_position: Option<[f64; 3]>,
    /// Its induced moment per unit primary field, A m^2 / T (0 = none).
    pub metal_strength: f64,
}

impl Default for EmConfig {
    fn default() -> Self {
        Self {
            profile: Profile::default(),
            snr_db: 58.0,
            relative_noise: 0.012,
            reference_distance_m: 1.0,
            max_range_m: 1.6,
            burst_start_prob: 0.002,
            mean_burst_len: 6.0,
            rate_hz: 120.0,
            jitter_ms: 0.3,
            metal_position: None,
            metal_strength: 0.0,
        }
    }
}

impl EmConfig {
    /// Parses a TOML profile; missing keys (in `[profile]` too) take the defaults.
    pub fn parse(text: &str, origin: &str) -> Result<Self, String> {
        let c: Self = toml::from_str(text).map_err(|e| format!("{origin}: {e}"))?;
        c.check().map_err(|e| format!("{origin}: {e}"))?;
        Ok(c)
    }

    /// Every parameter finite and within what a tracker can be (the rate bounds the
    /// memory a simulation takes: samples = duration x rate).
    pub fn check(&self) -> Result<(), String> {
        let p = &self.profile;
        let mut values: Vec<(&str, f64, f64, f64)> = vec![
            ("snr_db", self.snr_db, -50.0, 200.0),
            ("relative_noise", self.relative_noise, 0.0, 1.0),
            ("reference_distance_m", self.reference_distance_m, 1e-3, 100.0),
            ("max_range_m", self.max_range_m, 1e-3, 100.0),
            ("burst_start_prob", self.burst_start_prob, 0.0, 1.0),
            ("mean_burst_len", self.mean_burst_len, 1.0, 1e6),
            ("rate_hz", self.rate_hz, 1.0, MAX_RATE_HZ),
            ("jitter_ms", self.jitter_ms, 0.0, 1000.0),
            ("metal_strength", self.metal_strength, -1e6, 1e6),
            ("profile.sensor_turns_area", p.sensor_turns_area, 1e-9, 1e3),
        ];
        for k in 0..3 {
            values.push(("profile.moments", p.moments[k], 1e-9, 1e6));
            values.push(("profile.frequencies_hz", p.frequencies_hz[k], 1.0, 1e9));
            values.push(("profile.gains", p.gains[k], 1e-9, 1e9));
            if let Some(m) = self.metal_position {
                values.push(("metal_position", m[k], -100.0, 100.0));
            }
        }
        for (name, v, lo, hi) in values {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(format!("{name} = {v}: expected a number in [{lo}, {hi}]"));
            }
        }
        Ok(())
    }

    /// Voltage noise standard deviation: the signal of a sensor at the reference
    /// distance (emitter axis, aligned) over the SNR.
    pub fn noise_sigma(&self) -> f64 {
        let p = Vec3::new(0.0, 0.0, self.reference_distance_m);
        self.profile.voltages(&p, &Mat3::identity()).norm() / 10f64.powf(self.snr_db / 20.0)
    }
}

/// One simulated recording at the output rate.
#[derive(Debug, Clone)]
pub struct Simulated {
    /// Output timestamps, seconds.
    pub timestamps: Vec<f64>,
    /// Delivered (noisy) readings, `frames x sensors`.
    pub readings: Vec<SensorReading>,
    /// The clean virtual sensors at the same times.
    pub clean: Vec<SensorReading>,
    /// Presence per reading.
    pub mask: Vec<bool>,
    /// [`flags`] per reading.
    pub flags: Vec<u8>,
}

/// Simulates `duration_s` seconds. `clean(t)` gives the world poses of the
/// emitter and of each sensor at time t; `prior[s]` is a direction (emitter frame)
/// sensor s is known to lie towards; output at `output_hz`.
pub fn simulate(
    config: &EmConfig,
    duration_s: f64,
    output_hz: f64,
    prior: &[Vec3],
    seed: u64,
    mut clean: impl FnMut(f64) -> (SensorReading, Vec<SensorReading>),
) -> Simulated {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let sensors = prior.len();
    let sigma = config.noise_sigma();
    let noise = Normal::new(0.0, sigma.max(0.0)).expect("finite sigma");
    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    let jitter = Normal::new(0.0, config.jitter_ms.max(0.0) * 1e-3).expect("finite jitter");
    let count = (duration_s * config.rate_hz).floor() as usize + 1;
    // Tracker samples.
    let mut times = Vec::with_capacity(count);
    let mut solved: Vec<Vec<Option<SensorReading>>> = vec![Vec::with_capacity(count); sensors];
    let mut sample_flags: Vec<Vec<u8>> = vec![Vec::with_capacity(count); sensors];
    let mut previous: Vec<Option<(Vec3, Mat3)>> = vec![None; sensors];
    let mut burst_left = vec![0usize; sensors];
    let metal = config.metal_position.map(Vec3::from);
    for i in 0..count {
        let t = (i as f64 / config.rate_hz + jitter.sample(&mut rng)).clamp(0.0, duration_s);
        times.push(t);
        let (emitter, world) = clean(t);
        for s in 0..sensors {
            let mut flag = 0u8;
            // Packet loss in bursts (a two-state channel).
            if burst_left[s] == 0 && rng.random::<f64>() < config.burst_start_prob {
                let p = 1.0 / config.mean_burst_len;
                burst_left[s] = 1 + (rng.random::<f64>().ln() / (1.0 - p).ln()).floor().max(0.0) as usize;
            }
            if burst_left[s] > 0 {
                burst_left[s] -= 1;
                solved[s].push(None);
                sample_flags[s].push(flags::DROPPED);
                continue;
            }
            let p = emitter.rotation.transpose() * (world[s].position - emitter.position);
            let r = emitter.rotation.transpose() * world[s].rotation;
            let mut v = config.profile.voltages(&p, &r);
            if let (Some(q), true) = (metal, config.metal_strength != 0.0) {
                // The object's induced moment m' = strength * B_k(q) adds a field at p.
                let scale = config.profile.emitter_scale();
                let primary = coupling(&q);
                let mut secondary = Mat3::zeros();
                for k in 0..3 {
                    let b = dipole_field(&(p - q), &(primary.column(k) * config.metal_strength));
                    secondary.set_row(k, &(b.transpose() * r * scale[k]));
                }
                let gains = Mat3::from_diagonal(&Vec3::from(config.profile.gains));
                v += secondary * gains;
                if (p - q).norm() < 0.3 {
                    flag |= flags::DISTORTED;
                }
            }
            for x in v.iter_mut() {
                *x += noise.sample(&mut rng) + *x * config.relative_noise * unit.sample(&mut rng);
            }
            let hint = SolveHint { previous: previous[s], prior: Some(prior[s]) };
            match solve(&config.profile, &v, &hint) {
                Ok(sol) if sol.position.norm() <= config.max_range_m => {
                    if sol.hemisphere == Hemisphere::Ambiguous {
                        flag |= flags::AMBIGUOUS;
                    }
                    previous[s] = Some((sol.position, sol.rotation));
                    let reading = SensorReading {
                        position: emitter.position + emitter.rotation * sol.position,
                        rotation: emitter.rotation * sol.rotation,
                    };
                    solved[s].push(Some(reading));
                    sample_flags[s].push(flag);
                }
                Ok(_) => {
                    solved[s].push(None);
                    sample_flags[s].push(flag | flags::OUT_OF_RANGE);
                }
                Err(_) => {
                    previous[s] = None;
                    solved[s].push(None);
                    sample_flags[s].push(flag | flags::SOLVE_FAILED);
                }
            }
        }
    }
    // Output rate: interpolate between the two tracker samples around each output
    // time; missing if either is missing (or the flags of the nearer one).
    let out_count = (duration_s * output_hz).floor() as usize + 1;
    let mut out = Simulated {
        timestamps: Vec::new(),
        readings: Vec::new(),
        clean: Vec::new(),
        mask: Vec::new(),
        flags: Vec::new(),
    };
    let mut k = 0usize;
    for o in 0..out_count {
        let t = o as f64 / output_hz;
        while k + 1 < times.len() && times[k + 1] <= t {
            k += 1;
        }
        let k1 = (k + 1).min(times.len() - 1);
        let span = times[k1] - times[k];
        let a = if span > 0.0 { ((t - times[k]) / span).clamp(0.0, 1.0) } else { 0.0 };
        let (_, world) = clean(t);
        out.timestamps.push(t);
        for s in 0..sensors {
            match (solved[s][k], solved[s][k1]) {
                (Some(x), Some(y)) => {
                    out.readings.push(SensorReading {
                        position: x.position * (1.0 - a) + y.position * a,
                        rotation: rotation::slerp_matrices(&x.rotation, &y.rotation, a),
                    });
                    out.mask.push(true);
                    out.flags.push(sample_flags[s][k] | sample_flags[s][k1]);
                }
                _ => {
                    // Missing samples are zeros with mask false (as in the EM-POSE data), never NaN.
                    out.readings.push(SensorReading { position: Vec3::zeros(), rotation: Mat3::zeros() });
                    out.mask.push(false);
                    out.flags.push(sample_flags[s][k] | sample_flags[s][k1]);
                }
            }
            out.clean.push(world[s]);
        }
    }
    out
}
