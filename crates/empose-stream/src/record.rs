//! `stream --record FILE`: every packet that arrives, appended as it arrives,
//! in a form a crash cannot corrupt. A header line, then records of
//! `[u32 length][u64 arrival, microseconds][packet][u32 CRC-32 of arrival and packet]`.
//! The writer hands its buffer to the operating system every `FLUSH` (so a
//! `kill -9` loses at most that much); the reader stops at the first record
//! that is cut short or fails its checksum and says so. Read back, the
//! packets are assembled into frames again and become a [`Recording`] that
//! `eval` and `infer` take like any other.

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use empose_sensors::{Recording, SensorReading};

use crate::assembler::{Assembler, AssemblerSettings};
use crate::packet::Packet;

/// The first bytes of a stream recording.
pub const MAGIC: &[u8] = b"EMPOSE-STREAM-RECORD 1\n";
/// The longest a packet waits in the writer's buffer.
pub const FLUSH: Duration = Duration::from_millis(500);

/// An error writing or reading a stream recording, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created, written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What failed.
        source: std::io::Error,
    },
    /// The file is not a stream recording, or its header is bad.
    #[error("{path}: {what}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        what: String,
    },
}

/// Appends packets to a new stream recording.
pub struct Recorder {
    out: BufWriter<File>,
    path: String,
    flushed: Instant,
    /// Packets written.
    pub packets: u64,
}

impl Recorder {
    /// Creates `path` (never over an existing file) with the receiver's sensor order in its header.
    pub fn create(path: &Path, sensors: &[String]) -> Result<Self, RecordError> {
        let name = path.display().to_string();
        let io = |source| RecordError::Io { path: name.clone(), source };
        let file = File::options().write(true).create_new(true).open(path).map_err(io)?;
        let mut out = BufWriter::with_capacity(1 << 16, file);
        let header = serde_json::json!({ "sensors": sensors }).to_string();
        out.write_all(MAGIC).and_then(|_| writeln!(out, "{header}")).and_then(|_| out.flush()).map_err(io)?;
        Ok(Self { out, path: name, flushed: Instant::now(), packets: 0 })
    }

    /// Appends one packet that arrived `arrival` after the server started.
    pub fn append(&mut self, arrival: Duration, packet: &[u8]) -> Result<(), RecordError> {
        let at = (arrival.as_micros() as u64).to_le_bytes();
        let mut crc = crc32fast::Hasher::new();
        crc.update(&at);
        crc.update(packet);
        let io = |source| RecordError::Io { path: self.path.clone(), source };
        self.out.write_all(&(packet.len() as u32).to_le_bytes()).map_err(io)?;
        self.out.write_all(&at).map_err(io)?;
        self.out.write_all(packet).map_err(io)?;
        self.out.write_all(&crc.finalize().to_le_bytes()).map_err(io)?;
        self.packets += 1;
        self.flush_if_due()
    }

    /// Hands the buffer to the operating system if it is `FLUSH` old.
    pub fn flush_if_due(&mut self) -> Result<(), RecordError> {
        if self.flushed.elapsed() >= FLUSH {
            self.flush()?;
        }
        Ok(())
    }

    /// Hands the buffer to the operating system now.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.flushed = Instant::now();
        self.out.flush().map_err(|source| RecordError::Io { path: self.path.clone(), source })
    }
}

/// Whether `bytes` (a file's start) begin a stream recording.
pub fn is_stream_record(bytes: &[u8]) -> bool {
    bytes.starts_with(MAGIC)
}

/// What reading a stream recording found.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadRecord {
    /// The frames, as a recording (timestamps from the tracker's clock, from 0;
    /// frames of which nothing arrived are there with every sensor missing).
    pub recording: Recording,
    /// Packets read.
    pub packets: u64,
    /// Why reading stopped before the end of the file, if it did (a record cut
    /// short by a crash, or one failing its checksum).
    pub stopped: Option<String>,
}

/// Reads a stream recording.
pub fn read(path: &Path) -> Result<ReadRecord, RecordError> {
    let name = path.display().to_string();
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| RecordError::Io { path: name.clone(), source })?;
    from_bytes(&name, &bytes)
}

/// Reads a stream recording's bytes; `name` stands for the file in errors.
pub fn from_bytes(name: &str, bytes: &[u8]) -> Result<ReadRecord, RecordError> {
    let name = name.to_string();
    let bad = |what: String| RecordError::Format { path: name.clone(), what };
    if !is_stream_record(bytes) {
        return Err(bad("not a stream recording (it does not start with 'EMPOSE-STREAM-RECORD 1')".into()));
    }
    let rest = &bytes[MAGIC.len()..];
    let line_end = rest.iter().position(|&b| b == b'\n').ok_or_else(|| bad("the header line has no end".into()))?;
    let header: serde_json::Value =
        serde_json::from_slice(&rest[..line_end]).map_err(|e| bad(format!("header: {e}")))?;
    let sensors: Vec<String> =
        serde_json::from_value(header["sensors"].clone()).map_err(|e| bad(format!("header field 'sensors': {e}")))?;
    if sensors.is_empty() || sensors.len() > 255 {
        return Err(bad(format!("header field 'sensors' lists {} sensors, expected 1 to 255", sensors.len())));
    }
    let mut at = &rest[line_end + 1..];
    let s = sensors.len();
    // A recording is read once, whole: wait for every part however late it came.
    let mut assembler = Assembler::new(AssemblerSettings { sensors: s, window: 64, max_wait: Duration::MAX });
    let (mut frames, mut packets, mut stopped) = (Vec::new(), 0u64, None);
    let mut offset = MAGIC.len() + line_end + 1;
    while !at.is_empty() {
        if at.len() < 16 {
            stopped = Some(format!("a record cut short at byte {offset}"));
            break;
        }
        let len = u32::from_le_bytes([at[0], at[1], at[2], at[3]]) as usize;
        if at.len() < 16 + len {
            stopped = Some(format!("a record cut short at byte {offset}"));
            break;
        }
        let (stamp, packet) = (&at[4..12], &at[12..12 + len]);
        let crc = u32::from_le_bytes([at[12 + len], at[13 + len], at[14 + len], at[15 + len]]);
        let mut h = crc32fast::Hasher::new();
        h.update(stamp);
        h.update(packet);
        if h.finalize() != crc {
            stopped = Some(format!("the record at byte {offset} fails its checksum"));
            break;
        }
        let arrival = Duration::from_micros(u64::from_le_bytes(stamp.try_into().unwrap_or([0; 8])));
        if let Ok(p) = Packet::decode(packet) {
            frames.extend(assembler.push(&p, arrival));
        }
        packets += 1;
        offset += 16 + len;
        at = &at[16 + len..];
    }
    frames.extend(assembler.finish());
    let (mut timestamps, mut readings, mut mask) = (Vec::new(), Vec::new(), Vec::new());
    let first = frames.first().map(|f| (f.sequence, f.timestamp_us));
    let mut previous: Option<(u32, u64)> = None;
    for f in &frames {
        // Frames of which nothing arrived: there, every sensor missing, their time between their neighbours'.
        if let Some((seq, ts)) = previous {
            let gap = f.sequence.wrapping_sub(seq).saturating_sub(1).min(100_000);
            let step = f.timestamp_us.saturating_sub(ts) as f64 / (gap + 1) as f64;
            for k in 1..=gap {
                timestamps.push((ts as f64 + step * k as f64 - first.map_or(0, |x| x.1) as f64) * 1e-6);
                readings.extend(std::iter::repeat_n(SensorReading::absent(), s));
                mask.extend(std::iter::repeat_n(false, s));
            }
        }
        timestamps.push(f.timestamp_us.saturating_sub(first.map_or(0, |x| x.1)) as f64 * 1e-6);
        readings.extend_from_slice(&f.readings);
        mask.extend_from_slice(&f.mask);
        previous = Some((f.sequence, f.timestamp_us));
    }
    let recording = Recording {
        sensor_names: sensors,
        timestamps,
        readings,
        mask,
        truth: None,
        offsets: None,
        worn_offsets: None,
        clean: None,
        flags: None,
        source: format!("stream recording {name}"),
    };
    Ok(ReadRecord { recording, packets, stopped })
}
