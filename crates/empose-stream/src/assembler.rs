//! Frames from packets as the network delivers them: late, duplicated,
//! reordered, lost or split. Frames leave in sequence order, each as soon as it
//! is complete and every earlier one has left; a frame still waiting for parts
//! is given up (sent on with the sensors it lacks masked) when a frame more
//! than `window` newer is complete or it has waited `max_wait`. A packet for a
//! frame that has already left is late: dropped and counted. Nothing here
//! panics on any input.

use std::collections::BTreeMap;
use std::time::Duration;

use empose_sensors::SensorReading;
use serde::Serialize;

use crate::packet::Packet;

/// A packet this far behind the next frame, or ahead of the newest, is taken
/// for a tracker that restarted its count: the assembler starts over.
pub const RESYNC_FRAMES: i64 = 1_000;

/// How long frames wait, and for how many sensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssemblerSettings {
    /// Sensors per frame (ids 0..sensors).
    pub sensors: usize,
    /// Frames a newer complete frame may be ahead before an incomplete one is given up
    /// (0: at once, the least latency; more tolerates reordering at the cost of waiting).
    pub window: u32,
    /// The longest a frame waits for its missing parts.
    pub max_wait: Duration,
}

/// A frame ready for the estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Its sequence number.
    pub sequence: u32,
    /// Its timestamp on the tracker's clock, microseconds.
    pub timestamp_us: u64,
    /// When its first packet arrived (the caller's clock, as given to `push`).
    pub arrived: Duration,
    /// One reading per sensor (absent where the mask is false).
    pub readings: Vec<SensorReading>,
    /// Which sensors have a usable sample.
    pub mask: Vec<bool>,
    /// Whether every packet of the frame arrived.
    pub complete: bool,
}

/// What the assembler has seen, by cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counts {
    /// Packets given to it.
    pub packets: u64,
    /// Frames sent on.
    pub frames: u64,
    /// Frames sent on with some of their packets missing.
    pub incomplete: u64,
    /// Frame numbers skipped: no packet of them arrived in time.
    pub lost: u64,
    /// Packets for a frame that had already left.
    pub late: u64,
    /// Packets received twice.
    pub duplicate: u64,
    /// Samples naming a sensor id past the sensors.
    pub unknown_sensor: u64,
    /// Packets whose frame disagrees with earlier packets of it (timestamp or part count).
    pub inconsistent: u64,
    /// Restarts of the frame count (a jump of more than RESYNC_FRAMES).
    pub resyncs: u64,
}

#[derive(Debug)]
struct Partial {
    timestamp_us: u64,
    arrived: Duration,
    parts: u8,
    received: Vec<bool>,
    readings: Vec<SensorReading>,
    mask: Vec<bool>,
}

impl Partial {
    fn complete(&self) -> bool {
        self.received.iter().all(|&r| r)
    }
}

/// Frames from packets (module doc).
#[derive(Debug)]
pub struct Assembler {
    settings: AssemblerSettings,
    /// The next frame to send on, unwrapped to 64 bits.
    next: Option<i64>,
    pending: BTreeMap<i64, Partial>,
    /// What happened so far.
    pub counts: Counts,
}

impl Assembler {
    /// An assembler that has seen nothing.
    pub fn new(settings: AssemblerSettings) -> Self {
        Self { settings, next: None, pending: BTreeMap::new(), counts: Counts::default() }
    }

    /// `sequence` unwrapped near the next frame (serial-number arithmetic, RFC 1982).
    fn unwrap(&self, sequence: u32) -> i64 {
        match self.next {
            None => sequence as i64,
            Some(next) => next + sequence.wrapping_sub(next as u32) as i32 as i64,
        }
    }

    /// Takes one packet that arrived at `now`; the frames it lets go, in order.
    pub fn push(&mut self, packet: &Packet, now: Duration) -> Vec<Frame> {
        self.counts.packets += 1;
        let mut seq = self.unwrap(packet.sequence);
        if let Some(next) = self.next {
            let newest = self.pending.keys().next_back().copied().unwrap_or(next - 1).max(next - 1);
            if seq < next - RESYNC_FRAMES || seq > newest + RESYNC_FRAMES {
                self.counts.resyncs += 1;
                self.pending.clear();
                self.next = None;
                seq = packet.sequence as i64;
            } else if seq < next {
                self.counts.late += 1;
                return Vec::new();
            }
        }
        let next = *self.next.get_or_insert(seq);
        if seq < next {
            self.counts.late += 1;
            return Vec::new();
        }
        let sensors = self.settings.sensors;
        let partial = self.pending.entry(seq).or_insert_with(|| Partial {
            timestamp_us: packet.timestamp_us,
            arrived: now,
            parts: packet.parts,
            received: vec![false; packet.parts as usize],
            readings: vec![SensorReading::absent(); sensors],
            mask: vec![false; sensors],
        });
        if partial.parts != packet.parts || partial.timestamp_us != packet.timestamp_us || packet.part >= packet.parts {
            self.counts.inconsistent += 1;
            return self.release(now);
        }
        let slot = &mut partial.received[packet.part as usize];
        if *slot {
            self.counts.duplicate += 1;
            return self.release(now);
        }
        *slot = true;
        for s in &packet.samples {
            let id = s.id as usize;
            if id >= sensors {
                self.counts.unknown_sensor += 1;
                continue;
            }
            if let Some(r) = s.reading() {
                partial.readings[id] = r;
                partial.mask[id] = true;
            }
        }
        self.release(now)
    }

    /// Lets go of frames that have waited `max_wait` by `now` (call it when no packet comes).
    pub fn tick(&mut self, now: Duration) -> Vec<Frame> {
        self.release(now)
    }

    /// Every frame still waiting, given up now (at the end of a stream).
    pub fn finish(&mut self) -> Vec<Frame> {
        let mut out = Vec::new();
        while !self.pending.is_empty() {
            out.extend(self.give_up());
        }
        out
    }

    fn release(&mut self, now: Duration) -> Vec<Frame> {
        let mut out = Vec::new();
        while let Some(next) = self.next {
            let Some((&first, partial)) = self.pending.iter().next() else { break };
            if first == next && partial.complete() {
                out.push(self.emit(first));
                continue;
            }
            let newest_complete = self.pending.iter().rev().find(|(_, p)| p.complete()).map(|(&k, _)| k);
            let overtaken = newest_complete.is_some_and(|k| k > next + self.settings.window as i64);
            let waited = now.saturating_sub(partial.arrived) >= self.settings.max_wait;
            if !(overtaken || waited) {
                break;
            }
            out.extend(self.give_up());
        }
        out
    }

    /// Gives up the next frame: sends it on incomplete if any of it came, else counts it lost.
    fn give_up(&mut self) -> Option<Frame> {
        let next = self.next?;
        if self.pending.contains_key(&next) {
            self.counts.incomplete += u64::from(!self.pending[&next].complete());
            return Some(self.emit(next));
        }
        // Skip the whole run of frames of which nothing came.
        let first = *self.pending.keys().next()?;
        self.counts.lost += (first - next) as u64;
        self.next = Some(first);
        None
    }

    fn emit(&mut self, seq: i64) -> Frame {
        let p = self.pending.remove(&seq).expect("emit is called on a pending frame");
        self.next = Some(seq + 1);
        self.counts.frames += 1;
        Frame {
            sequence: seq as u32,
            timestamp_us: p.timestamp_us,
            arrived: p.arrived,
            complete: p.complete(),
            readings: p.readings,
            mask: p.mask,
        }
    }
}
