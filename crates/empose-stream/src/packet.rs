//! The sensor packet: what a tracker sends empose, one frame per packet or a
//! frame split across several (docs/stream.md has the table). Little-endian,
//! fixed-size records, so that a parser can check every byte's meaning and a
//! tracker's firmware can write it without a serialisation library.

use empose_body::{Mat3, Vec3};
use empose_sensors::SensorReading;
use nalgebra::{Quaternion, UnitQuaternion};

/// The first four bytes of every packet.
pub const MAGIC: [u8; 4] = *b"EMPK";
/// The packet format version this code writes and reads.
pub const VERSION: u8 = 1;
/// Bytes of the header.
pub const HEADER_LEN: usize = 24;
/// Bytes of one sensor record.
pub const RECORD_LEN: usize = 32;
/// Sensor records one packet can hold (its length must fit a u16).
pub const MAX_RECORDS: usize = 255;

/// What a tracker says about one sensor's sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// A valid sample.
    Ok,
    /// No sample this frame (out of range, occluded, not worn).
    Missing,
    /// A sample the tracker itself flags as unreliable; treated as missing.
    Degraded,
}

impl Status {
    fn code(self) -> u8 {
        match self {
            Self::Ok => 0,
            Self::Missing => 1,
            Self::Degraded => 2,
        }
    }
}

/// One sensor's sample in a packet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSample {
    /// The sensor's index in the estimator's sensor list.
    pub id: u8,
    /// The tracker's status for it.
    pub status: Status,
    /// Position, metres, in the tracker's frame.
    pub position: [f32; 3],
    /// Orientation as a unit quaternion (w, x, y, z).
    pub rotation: [f32; 4],
}

impl SensorSample {
    /// The sample as a reading, or `None` if it is not usable (status, or
    /// non-finite values, or a quaternion far from unit length).
    pub fn reading(&self) -> Option<SensorReading> {
        if self.status != Status::Ok || self.position.iter().chain(&self.rotation).any(|v| !v.is_finite()) {
            return None;
        }
        let [w, x, y, z] = self.rotation.map(f64::from);
        let norm = (w * w + x * x + y * y + z * z).sqrt();
        // A tracker's f32 quaternion is unit to ~1e-6; 1% off is not a rounding error but garbage.
        if (norm - 1.0).abs() > 0.01 {
            return None;
        }
        let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let position = Vec3::new(self.position[0] as f64, self.position[1] as f64, self.position[2] as f64);
        Some(SensorReading { position, rotation: Mat3::from(q.to_rotation_matrix()) })
    }

    /// A sample from a reading (for `replay` and tests).
    pub fn from_reading(id: u8, reading: &SensorReading) -> Self {
        let q = UnitQuaternion::from_matrix(&reading.rotation);
        Self {
            id,
            status: Status::Ok,
            position: [reading.position.x as f32, reading.position.y as f32, reading.position.z as f32],
            rotation: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        }
    }

    /// A sample saying that sensor `id` has no data.
    pub fn missing(id: u8) -> Self {
        Self { id, status: Status::Missing, position: [0.0; 3], rotation: [1.0, 0.0, 0.0, 0.0] }
    }
}

/// One packet: part `part` of `parts` of frame `sequence`.
#[derive(Debug, Clone, PartialEq)]
pub struct Packet {
    /// Frame number, counting up by one per frame; wraps at 2^32.
    pub sequence: u32,
    /// When the frame was sampled, microseconds on the tracker's clock.
    pub timestamp_us: u64,
    /// This packet's index among the frame's packets.
    pub part: u8,
    /// How many packets the frame is split across (at least 1).
    pub parts: u8,
    /// The sensor samples this packet carries.
    pub samples: Vec<SensorSample>,
}

/// Why bytes are not a packet; each names the field and what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    /// Fewer bytes than the header or than the header's length says.
    #[error("packet of {got} bytes: {what} needs {need}")]
    Short {
        /// Bytes received.
        got: usize,
        /// Bytes needed.
        need: usize,
        /// What needed them.
        what: &'static str,
    },
    /// A field holds a value the format does not allow.
    #[error("packet field '{field}' is {value}: expected {expected}")]
    Field {
        /// The field.
        field: &'static str,
        /// Its value.
        value: u64,
        /// What it must be.
        expected: &'static str,
    },
}

fn field(field: &'static str, value: u64, expected: &'static str) -> PacketError {
    PacketError::Field { field, value, expected }
}

impl Packet {
    /// Bytes of this packet on the wire.
    pub fn len(&self) -> usize {
        HEADER_LEN + RECORD_LEN * self.samples.len()
    }

    /// Whether it carries no samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The packet's bytes; at most [`MAX_RECORDS`] samples.
    pub fn encode(&self) -> Vec<u8> {
        let count = self.samples.len().min(MAX_RECORDS);
        let mut out = Vec::with_capacity(HEADER_LEN + RECORD_LEN * count);
        out.extend_from_slice(&MAGIC);
        out.push(VERSION);
        out.push(0);
        out.extend_from_slice(&((HEADER_LEN + RECORD_LEN * count) as u16).to_le_bytes());
        out.extend_from_slice(&self.sequence.to_le_bytes());
        out.extend_from_slice(&self.timestamp_us.to_le_bytes());
        out.extend_from_slice(&[self.part, self.parts, count as u8, 0]);
        for s in &self.samples[..count] {
            out.extend_from_slice(&[s.id, s.status.code(), 0, 0]);
            for v in s.position.iter().chain(&s.rotation) {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out
    }

    /// The length a packet starting with `header` declares (for TCP framing);
    /// an error if the header is not a packet header.
    pub fn declared_len(header: &[u8]) -> Result<usize, PacketError> {
        if header.len() < 8 {
            return Err(PacketError::Short { got: header.len(), need: 8, what: "the magic, version and length" });
        }
        if header[..4] != MAGIC {
            return Err(field(
                "magic",
                u32::from_le_bytes([header[0], header[1], header[2], header[3]]) as u64,
                "'EMPK'",
            ));
        }
        if header[4] != VERSION {
            return Err(field("version", header[4] as u64, "1"));
        }
        let len = u16::from_le_bytes([header[6], header[7]]) as usize;
        if len < HEADER_LEN || !(len - HEADER_LEN).is_multiple_of(RECORD_LEN) {
            return Err(field("length", len as u64, "24 + 32 x records"));
        }
        Ok(len)
    }

    /// Parses one packet that fills `bytes` exactly.
    pub fn decode(bytes: &[u8]) -> Result<Self, PacketError> {
        let len = Self::declared_len(bytes)?;
        if bytes.len() < HEADER_LEN {
            return Err(PacketError::Short { got: bytes.len(), need: HEADER_LEN, what: "the header" });
        }
        if bytes.len() != len {
            return Err(PacketError::Short { got: bytes.len(), need: len, what: "the declared length" });
        }
        if bytes[5] != 0 {
            return Err(field("flags", bytes[5] as u64, "0"));
        }
        // Reserved bytes must be zero, so that a later version can give them a meaning.
        if bytes[23] != 0 {
            return Err(field("reserved", bytes[23] as u64, "0"));
        }
        let u32_at = |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
        let sequence = u32_at(8);
        let timestamp_us = u32_at(12) as u64 | ((u32_at(16) as u64) << 32);
        let (part, parts, count) = (bytes[20], bytes[21], bytes[22] as usize);
        if parts == 0 {
            return Err(field("parts", 0, "at least 1"));
        }
        if part >= parts {
            return Err(field("part", part as u64, "below 'parts'"));
        }
        if count * RECORD_LEN + HEADER_LEN != len {
            return Err(field("count", count as u64, "(length - 24) / 32"));
        }
        let f32_at = |i: usize| f32::from_bits(u32_at(i));
        let samples = (0..count)
            .map(|k| {
                let r = HEADER_LEN + k * RECORD_LEN;
                if bytes[r + 2] != 0 || bytes[r + 3] != 0 {
                    return Err(field("record reserved", u16::from_le_bytes([bytes[r + 2], bytes[r + 3]]) as u64, "0"));
                }
                let status = match bytes[r + 1] {
                    0 => Status::Ok,
                    1 => Status::Missing,
                    2 => Status::Degraded,
                    other => return Err(field("status", other as u64, "0 (ok), 1 (missing) or 2 (degraded)")),
                };
                Ok(SensorSample {
                    id: bytes[r],
                    status,
                    position: [f32_at(r + 4), f32_at(r + 8), f32_at(r + 12)],
                    rotation: [f32_at(r + 16), f32_at(r + 20), f32_at(r + 24), f32_at(r + 28)],
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { sequence, timestamp_us, part, parts, samples })
    }

    /// Frame `sequence`'s samples as packets of at most `per_packet` samples each.
    pub fn split(sequence: u32, timestamp_us: u64, samples: &[SensorSample], per_packet: usize) -> Vec<Self> {
        let per = per_packet.clamp(1, MAX_RECORDS);
        let chunks: Vec<&[SensorSample]> =
            if samples.is_empty() { vec![&[][..]] } else { samples.chunks(per).collect() };
        let parts = chunks.len().min(255) as u8;
        chunks
            .into_iter()
            .take(255)
            .enumerate()
            .map(|(i, c)| Self { sequence, timestamp_us, part: i as u8, parts, samples: c.to_vec() })
            .collect()
    }
}
