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

/// A world-pose buffer entry before `clean` fills it.
const UNSET: SensorReading = SensorReading {
    position: Vec3::new(0.0, 0.0, 0.0),
    rotation: Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
};

/// The tracker's samples of every sensor, before resampling to the output rate.
struct Samples {
    /// Sample times, seconds.
    times: Vec<f64>,
    /// Per sensor, per sample: the solved world pose (None: no reading).
    solved: Vec<Vec<Option<SensorReading>>>,
    /// Per sensor, per sample: [`flags`].
    flags: Vec<Vec<u8>>,
}

/// One sensor's channel: its packet-loss burst and the last solution (the
/// solver's hint for the next sample).
#[derive(Clone, Copy, Default)]
struct Channel {
    burst_left: usize,
    previous: Option<(Vec3, Mat3)>,
}

impl Channel {
    /// Whether this sample's packet is lost (bursts of geometric length: a two-state channel).
    fn dropped(&mut self, config: &EmConfig, rng: &mut impl Rng) -> bool {
        if self.burst_left == 0 && rng.random::<f64>() < config.burst_start_prob {
            let p = 1.0 / config.mean_burst_len;
            self.burst_left = 1 + (rng.random::<f64>().ln() / (1.0 - p).ln()).floor().max(0.0) as usize;
        }
        if self.burst_left == 0 {
            return false;
        }
        self.burst_left -= 1;
        true
    }
}

/// The clean voltages (Eq. 2) of a sensor at `p`, `r` in the emitter frame, plus
/// the field a metal object induces, with the DISTORTED flag near it.
fn voltages(config: &EmConfig, p: &Vec3, r: &Mat3) -> (Mat3, u8) {
    let mut v = config.profile.voltages(p, r);
    let Some(q) = config.metal_position.map(Vec3::from).filter(|_| config.metal_strength != 0.0) else {
        return (v, 0);
    };
    // The object's induced moment m' = strength * B_k(q) adds a field at p.
    let scale = config.profile.emitter_scale();
    let primary = coupling(&q);
    let mut secondary = Mat3::zeros();
    for k in 0..3 {
        let b = dipole_field(&(p - q), &(primary.column(k) * config.metal_strength));
        secondary.set_row(k, &(b.transpose() * r * scale[k]));
    }
    v += secondary * Mat3::from_diagonal(&Vec3::from(config.profile.gains));
    (v, if (p - q).norm() < 0.3 { flags::DISTORTED } else { 0 })
}

/// Noise sources of one simulation.
struct Noise {
    voltage: Normal<f64>,
    unit: Normal<f64>,
    jitter: Normal<f64>,
}

impl Noise {
    fn new(config: &EmConfig) -> Self {
        Self {
            voltage: Normal::new(0.0, config.noise_sigma().max(0.0)).expect("finite sigma"),
            unit: Normal::new(0.0, 1.0).expect("unit normal"),
            jitter: Normal::new(0.0, config.jitter_ms.max(0.0) * 1e-3).expect("finite jitter"),
        }
    }
}

/// One sample of one sensor: its voltages with noise, solved (with the
/// channel's hint and the prior direction) and mapped back to the world.
fn measure(
    config: &EmConfig,
    noise: &Noise,
    rng: &mut impl Rng,
    channel: &mut Channel,
    prior: Vec3,
    emitter: &SensorReading,
    world: &SensorReading,
) -> (Option<SensorReading>, u8) {
    let p = emitter.rotation.transpose() * (world.position - emitter.position);
    let r = emitter.rotation.transpose() * world.rotation;
    let (mut v, flag) = voltages(config, &p, &r);
    for x in v.iter_mut() {
        *x += noise.voltage.sample(rng) + *x * config.relative_noise * noise.unit.sample(rng);
    }
    let hint = SolveHint { previous: channel.previous, prior: Some(prior) };
    match solve(&config.profile, &v, &hint) {
        Ok(sol) if sol.position.norm() <= config.max_range_m => {
            channel.previous = Some((sol.position, sol.rotation));
            let ambiguous = if sol.hemisphere == Hemisphere::Ambiguous { flags::AMBIGUOUS } else { 0 };
            let reading = SensorReading {
                position: emitter.position + emitter.rotation * sol.position,
                rotation: emitter.rotation * sol.rotation,
            };
            (Some(reading), flag | ambiguous)
        }
        Ok(_) => (None, flag | flags::OUT_OF_RANGE),
        Err(_) => {
            channel.previous = None;
            (None, flag | flags::SOLVE_FAILED)
        }
    }
}

/// The tracker's samples at its own rate, with jittered timestamps.
fn track(
    config: &EmConfig,
    duration_s: f64,
    prior: &[Vec3],
    seed: u64,
    clean: &mut impl FnMut(f64, &mut [SensorReading]) -> SensorReading,
) -> Samples {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let noise = Noise::new(config);
    let count = (duration_s * config.rate_hz).floor() as usize + 1;
    let mut out = Samples {
        times: Vec::with_capacity(count),
        solved: vec![Vec::with_capacity(count); prior.len()],
        flags: vec![Vec::with_capacity(count); prior.len()],
    };
    let mut channels = vec![Channel::default(); prior.len()];
    let mut world = vec![UNSET; prior.len()];
    for i in 0..count {
        let t = (i as f64 / config.rate_hz + noise.jitter.sample(&mut rng)).clamp(0.0, duration_s);
        out.times.push(t);
        let emitter = clean(t, &mut world);
        for (s, channel) in channels.iter_mut().enumerate() {
            let (reading, flag) = if channel.dropped(config, &mut rng) {
                (None, flags::DROPPED)
            } else {
                measure(config, &noise, &mut rng, channel, prior[s], &emitter, &world[s])
            };
            out.solved[s].push(reading);
            out.flags[s].push(flag);
        }
    }
    out
}

/// The samples at the output rate: interpolated between the two tracker samples
/// around each output time; missing if either is missing, with the flags of both.
fn resample(
    samples: &Samples,
    duration_s: f64,
    output_hz: f64,
    clean: &mut impl FnMut(f64, &mut [SensorReading]) -> SensorReading,
) -> Simulated {
    let times = &samples.times;
    let mut world = vec![UNSET; samples.solved.len()];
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
        clean(t, &mut world);
        out.timestamps.push(t);
        for (s, solved) in samples.solved.iter().enumerate() {
            let reading = match (solved[k], solved[k1]) {
                (Some(x), Some(y)) => Some(SensorReading {
                    position: x.position * (1.0 - a) + y.position * a,
                    rotation: rotation::slerp_matrices(&x.rotation, &y.rotation, a),
                }),
                _ => None,
            };
            // Missing samples are zeros with mask false (as in the EM-POSE data), never NaN.
            out.readings.push(reading.unwrap_or(SensorReading { position: Vec3::zeros(), rotation: Mat3::zeros() }));
            out.mask.push(reading.is_some());
            out.flags.push(samples.flags[s][k] | samples.flags[s][k1]);
            out.clean.push(world[s]);
        }
    }
    out
}

/// Simulates `duration_s` seconds. `clean(t, world)` writes the world pose of
/// each sensor at time t into `world` (one per prior) and returns the
/// emitter's; `prior[s]` is a direction (emitter frame) sensor s is known to
/// lie towards; output at `output_hz`.
pub fn simulate(
    config: &EmConfig,
    duration_s: f64,
    output_hz: f64,
    prior: &[Vec3],
    seed: u64,
    mut clean: impl FnMut(f64, &mut [SensorReading]) -> SensorReading,
) -> Simulated {
    let samples = track(config, duration_s, prior, seed, &mut clean);
    resample(&samples, duration_s, output_hz, &mut clean)
}
