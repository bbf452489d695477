//! `empose replay`: a recording sent as a tracker would send it, with the
//! network's faults on demand (seeded, so a run can be repeated): independent
//! loss, outages of a given length (one a second on average), packets held
//! back behind the next one, and random delay.

use std::io::Write;
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::packet::{Packet, SensorSample};
use crate::server::Endpoint;

/// The faults `replay` puts on the wire.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Faults {
    /// Probability that a packet is lost.
    pub loss: f64,
    /// Length of outages, milliseconds (0: none); they start one a second on average.
    pub burst_ms: f64,
    /// Probability that a packet is sent after the one behind it.
    pub reorder: f64,
    /// Each packet is delayed by up to this, milliseconds (uniformly).
    pub jitter_ms: f64,
    /// Seed of every draw.
    pub seed: u64,
}

/// One packet and when to send it, from the start of the replay.
#[derive(Debug, Clone, PartialEq)]
pub struct Scheduled {
    /// Send time.
    pub at: Duration,
    /// Its bytes.
    pub bytes: Vec<u8>,
}

/// What the faults did to a replay.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ReplayCounts {
    /// Frames replayed.
    pub frames: u64,
    /// Packets made.
    pub packets: u64,
    /// Packets lost at random.
    pub lost: u64,
    /// Packets lost in outages.
    pub burst_lost: u64,
    /// Packets sent after the next one.
    pub reordered: u64,
    /// Packets sent.
    pub sent: u64,
}

/// Frames of samples from readings and presence (`frames x sensors`, ids in
/// that sensor order): a missing reading becomes a `Missing` sample.
pub fn frames_of(readings: &[empose_sensors::SensorReading], mask: &[bool], sensors: usize) -> Vec<Vec<SensorSample>> {
    readings
        .chunks(sensors.max(1))
        .zip(mask.chunks(sensors.max(1)))
        .map(|(r, m)| {
            (0..r.len())
                .map(|i| if m[i] { SensorSample::from_reading(i as u8, &r[i]) } else { SensorSample::missing(i as u8) })
                .collect()
        })
        .collect()
}

/// The packets of `frames` (each a frame's samples) at `rate` frames/s, at
/// most `per_packet` samples a packet, with `faults`: in send order.
pub fn schedule(
    frames: &[Vec<SensorSample>],
    rate: f64,
    per_packet: usize,
    faults: &Faults,
) -> (Vec<Scheduled>, ReplayCounts) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(faults.seed);
    let mut counts = ReplayCounts { frames: frames.len() as u64, ..Default::default() };
    let period = 1.0 / rate.max(1e-6);
    // Outage windows [start, start + burst): exponential gaps of mean 1 s.
    let span = frames.len() as f64 * period;
    let mut outages = Vec::new();
    if faults.burst_ms > 0.0 {
        let mut t = 0.0;
        loop {
            t += -(1.0 - rng.random::<f64>()).ln();
            if t >= span {
                break;
            }
            outages.push((t, t + faults.burst_ms / 1000.0));
        }
    }
    let mut out: Vec<Scheduled> = Vec::new();
    for (k, samples) in frames.iter().enumerate() {
        let t = k as f64 * period;
        for p in Packet::split(k as u32, (t * 1e6) as u64, samples, per_packet) {
            counts.packets += 1;
            if rng.random::<f64>() < faults.loss {
                counts.lost += 1;
                continue;
            }
            if outages.iter().any(|&(a, b)| t >= a && t < b) {
                counts.burst_lost += 1;
                continue;
            }
            let delay = if faults.jitter_ms > 0.0 { rng.random::<f64>() * faults.jitter_ms / 1000.0 } else { 0.0 };
            out.push(Scheduled { at: Duration::from_secs_f64(t + delay), bytes: p.encode() });
        }
    }
    out.sort_by_key(|s| s.at);
    // Held back behind the next packet: the two swap send times.
    let mut i = 0;
    while i + 1 < out.len() {
        if rng.random::<f64>() < faults.reorder {
            let (a, b) = (out[i].at, out[i + 1].at);
            out.swap(i, i + 1);
            out[i].at = a;
            out[i + 1].at = b;
            counts.reordered += 1;
            i += 2;
        } else {
            i += 1;
        }
    }
    counts.sent = out.len() as u64;
    (out, counts)
}

/// Sends `packets` at their times (from now) to `target`.
pub fn send(packets: &[Scheduled], target: Endpoint) -> std::io::Result<()> {
    let start = Instant::now();
    let wait = |at: Duration| {
        let now = start.elapsed();
        if at > now {
            std::thread::sleep(at - now);
        }
    };
    match target {
        Endpoint::Udp(addr) => {
            let bind: SocketAddr =
                if addr.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }.parse().expect("a literal address");
            let socket = UdpSocket::bind(bind)?;
            for p in packets {
                wait(p.at);
                socket.send_to(&p.bytes, addr)?;
            }
        }
        Endpoint::Tcp(addr) => {
            let mut conn = TcpStream::connect(addr)?;
            conn.set_nodelay(true)?;
            for p in packets {
                wait(p.at);
                conn.write_all(&p.bytes)?;
            }
        }
    }
    Ok(())
}
