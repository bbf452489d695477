//! The packet format's round trip and its refusals, and frame assembly under
//! every network fault the stream must survive: loss, duplicates, reordering,
//! split frames, timeouts, the sequence number wrapping and a tracker restart.

use std::time::Duration;

use empose_body::{Mat3, Vec3};
use empose_sensors::SensorReading;
use empose_stream::packet::{HEADER_LEN, RECORD_LEN};
use empose_stream::{Assembler, AssemblerSettings, Packet, PacketError, SensorSample, Status};
use proptest::prelude::*;

fn reading(k: f64) -> SensorReading {
    let axis = Vec3::new(0.3, -0.5, 0.8).normalize();
    let rotation = Mat3::from(nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), 0.1 * k));
    SensorReading { position: Vec3::new(0.1 * k, 1.0, -0.2 * k), rotation }
}

/// Frame `seq` of `sensors` sensors, every sample present, split `per_packet` samples a packet.
fn frame(seq: u32, sensors: usize, per_packet: usize) -> Vec<Packet> {
    let samples: Vec<SensorSample> =
        (0..sensors).map(|i| SensorSample::from_reading(i as u8, &reading(seq as f64 + i as f64))).collect();
    Packet::split(seq, 1_000 * seq as u64, &samples, per_packet)
}

fn settings(sensors: usize, window: u32) -> AssemblerSettings {
    AssemblerSettings { sensors, window, max_wait: Duration::from_millis(20) }
}

fn ms(t: u64) -> Duration {
    Duration::from_millis(t)
}

#[test]
fn a_packet_round_trips_and_its_reading_is_the_sample() {
    let r = reading(3.0);
    let p = Packet {
        sequence: 0xdead_beef,
        timestamp_us: 0x0123_4567_89ab_cdef,
        part: 1,
        parts: 3,
        samples: vec![SensorSample::from_reading(4, &r), SensorSample::missing(7)],
    };
    let bytes = p.encode();
    assert_eq!(bytes.len(), HEADER_LEN + 2 * RECORD_LEN);
    assert_eq!(&bytes[..4], b"EMPK");
    assert_eq!(Packet::decode(&bytes).unwrap(), p);
    let back = p.samples[0].reading().unwrap();
    assert!((back.position - r.position).norm() < 1e-6);
    assert!((back.rotation - r.rotation).norm() < 1e-6);
    assert_eq!(p.samples[1].reading(), None);
}

#[test]
fn bad_packets_are_refused_by_field() {
    let good = frame(5, 3, 12).remove(0).encode();
    for cut in 0..good.len() {
        assert!(Packet::decode(&good[..cut]).is_err(), "a packet cut to {cut} bytes was taken");
    }
    let with = |at: usize, v: u8| {
        let mut b = good.clone();
        b[at] = v;
        Packet::decode(&b).unwrap_err()
    };
    assert!(matches!(with(0, b'X'), PacketError::Field { field: "magic", .. }));
    assert!(matches!(with(4, 2), PacketError::Field { field: "version", .. }));
    assert!(matches!(with(5, 1), PacketError::Field { field: "flags", .. }));
    assert!(matches!(with(6, 25), PacketError::Field { field: "length", .. }));
    assert!(matches!(with(20, 1), PacketError::Field { field: "part", .. }));
    assert!(matches!(with(21, 0), PacketError::Field { field: "parts", .. }));
    assert!(matches!(with(22, 2), PacketError::Field { field: "count", .. }));
    assert!(matches!(with(HEADER_LEN + 1, 9), PacketError::Field { field: "status", .. }));
    assert!(matches!(with(23, 1), PacketError::Field { field: "reserved", .. }));
    assert!(matches!(with(HEADER_LEN + 3, 12), PacketError::Field { field: "record reserved", .. }));
    let text = with(HEADER_LEN + 1, 9).to_string();
    assert!(text.contains("'status' is 9"), "{text}");
    let mut long = good.clone();
    long.push(0);
    assert!(matches!(Packet::decode(&long), Err(PacketError::Short { what: "the declared length", .. })));
}

#[test]
fn unusable_samples_are_missing_not_garbage() {
    let mut s = SensorSample::from_reading(0, &reading(1.0));
    s.rotation = [0.5, 0.0, 0.0, 0.0];
    assert_eq!(s.reading(), None, "a quaternion of length 0.5");
    let mut s = SensorSample::from_reading(0, &reading(1.0));
    s.position[1] = f32::NAN;
    assert_eq!(s.reading(), None);
    let mut s = SensorSample::from_reading(0, &reading(1.0));
    s.status = Status::Degraded;
    assert_eq!(s.reading(), None);
}

#[test]
fn in_order_frames_leave_at_once() {
    let mut a = Assembler::new(settings(4, 0));
    for seq in 0..5 {
        let out = a.push(&frame(seq, 4, 12)[0], ms(seq as u64));
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].sequence, seq);
        assert!(out[0].complete && out[0].mask.iter().all(|&m| m));
        assert!((out[0].readings[2].position - reading(seq as f64 + 2.0).position).norm() < 1e-6);
    }
    assert_eq!(a.counts.frames, 5);
    assert_eq!(a.counts.lost + a.counts.late + a.counts.duplicate, 0);
}

#[test]
fn lost_and_late_frames_are_counted_and_never_reordered() {
    let mut a = Assembler::new(settings(2, 0));
    let mut seen = Vec::new();
    for (t, seq) in [0u32, 1, 3, 2, 4, 4, 7].into_iter().enumerate() {
        seen.extend(a.push(&frame(seq, 2, 12)[0], ms(t as u64)).into_iter().map(|f| f.sequence));
    }
    assert_eq!(seen, [0, 1, 3, 4, 7]);
    assert_eq!((a.counts.lost, a.counts.late, a.counts.duplicate), (3, 2, 0), "{:?}", a.counts);
    // The second 4 came after 4 had left: late, not a duplicate of a waiting frame.
}

#[test]
fn a_reorder_window_puts_swapped_frames_back_in_order() {
    let mut a = Assembler::new(settings(2, 2));
    let mut seen = Vec::new();
    for (t, seq) in [0u32, 2, 1, 3, 5, 6, 7, 4].into_iter().enumerate() {
        seen.extend(a.push(&frame(seq, 2, 12)[0], ms(t as u64)).into_iter().map(|f| f.sequence));
    }
    // 4 is given up once 7 (more than 2 frames newer) is complete; its late packet is dropped.
    assert_eq!(seen, [0, 1, 2, 3, 5, 6, 7]);
    assert_eq!((a.counts.lost, a.counts.late), (1, 1), "{:?}", a.counts);
}

#[test]
fn split_frames_wait_for_their_parts_and_go_on_masked() {
    let mut a = Assembler::new(settings(6, 0));
    let f0 = frame(0, 6, 2); // 3 packets
    assert_eq!(f0.len(), 3);
    assert!(a.push(&f0[0], ms(0)).is_empty());
    assert!(a.push(&f0[2], ms(1)).is_empty());
    assert!(a.push(&f0[2], ms(1)).is_empty());
    assert_eq!(a.counts.duplicate, 1);
    let out = a.push(&f0[1], ms(2));
    assert_eq!(out.len(), 1);
    assert!(out[0].complete && out[0].mask.iter().all(|&m| m));
    // Frame 1 loses its middle packet; frame 2 arrives whole and lets 1 go, masked.
    let (f1, f2) = (frame(1, 6, 2), frame(2, 6, 2));
    a.push(&f1[0], ms(3));
    a.push(&f1[2], ms(3));
    let mut out = Vec::new();
    for p in &f2 {
        out.extend(a.push(p, ms(4)));
    }
    assert_eq!(out.iter().map(|f| f.sequence).collect::<Vec<_>>(), [1, 2]);
    assert_eq!(out[0].mask, [true, true, false, false, true, true]);
    assert!(!out[0].complete && out[1].complete);
    assert_eq!(a.counts.incomplete, 1);
}

#[test]
fn a_frame_that_waits_too_long_is_let_go_by_the_clock() {
    let mut a = Assembler::new(settings(4, 0));
    let f = frame(0, 4, 2);
    assert!(a.push(&f[0], ms(100)).is_empty());
    assert!(a.tick(ms(119)).is_empty());
    let out = a.tick(ms(120));
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].mask, [true, true, false, false]);
    assert_eq!(out[0].arrived, ms(100));
}

#[test]
fn the_sequence_number_wraps_and_a_restart_resyncs() {
    let mut a = Assembler::new(settings(1, 0));
    let mut seen = Vec::new();
    for (t, seq) in [u32::MAX - 1, u32::MAX, 0, 1].into_iter().enumerate() {
        seen.extend(a.push(&frame(seq, 1, 12)[0], ms(t as u64)).into_iter().map(|f| f.sequence));
    }
    assert_eq!(seen, [u32::MAX - 1, u32::MAX, 0, 1]);
    assert_eq!(a.counts.late + a.counts.lost, 0);
    // The tracker restarts its count at 50,000 frames further on: taken as a restart, not 50,000 losses.
    let out = a.push(&frame(50_000, 1, 12)[0], ms(10));
    assert_eq!(out.len(), 1);
    assert_eq!((a.counts.resyncs, a.counts.lost), (1, 0));
}

#[test]
fn unknown_sensors_and_inconsistent_parts_are_counted() {
    let mut a = Assembler::new(settings(2, 0));
    let mut p = frame(0, 3, 12).remove(0);
    let out = a.push(&p, ms(0));
    assert_eq!(out[0].mask, [true, true]);
    assert_eq!(a.counts.unknown_sensor, 1);
    p.sequence = 1;
    p.parts = 2;
    a.push(&p, ms(1));
    p.timestamp_us += 1;
    p.part = 1;
    a.push(&p, ms(1));
    assert_eq!(a.counts.inconsistent, 1);
}

proptest! {
    /// Whatever the network does to a clean stream, frames leave in strictly
    /// increasing order, each carrying exactly what was sent for it, and every
    /// frame number is accounted for once: sent on, or counted lost.
    #[test]
    fn any_fault_pattern_keeps_order_and_accounts_for_every_frame(
        ops in prop::collection::vec((0u8..4, 0u8..3), 1..120),
        window in 0u32..4,
    ) {
        let sensors = 5;
        let mut a = Assembler::new(settings(sensors, window));
        let mut queue: Vec<Packet> = Vec::new();
        let mut out = Vec::new();
        let mut t = 0u64;
        let mut first_pushed: Option<u32> = None;
        for (seq, (fate, shift)) in ops.iter().enumerate() {
            for p in frame(seq as u32, sensors, 2) {
                match fate {
                    0 => {} // lost
                    1 => { queue.push(p.clone()); queue.push(p); } // duplicated
                    _ => queue.insert(queue.len().saturating_sub(*shift as usize), p), // reordered a little
                }
            }
            // Deliver all but the last few queued packets, then tick the clock.
            while queue.len() > 2 {
                t += 1;
                let p = queue.remove(0);
                first_pushed.get_or_insert(p.sequence);
                out.extend(a.push(&p, ms(t)));
            }
            out.extend(a.tick(ms(t)));
        }
        for p in queue.drain(..) {
            t += 1;
            first_pushed.get_or_insert(p.sequence);
            out.extend(a.push(&p, ms(t)));
        }
        out.extend(a.finish());
        for w in out.windows(2) {
            prop_assert!(w[0].sequence < w[1].sequence);
        }
        for f in &out {
            for (i, (&m, r)) in f.mask.iter().zip(&f.readings).enumerate() {
                if m {
                    let sent = reading(f.sequence as f64 + i as f64);
                    prop_assert!((r.position - sent.position).norm() < 1e-5);
                }
            }
        }
        // The assembler starts at the first packet it sees; from there every number is sent on or lost.
        if let (Some(start), Some(last)) = (first_pushed, out.last()) {
            prop_assert_eq!(out.len() as u64 + a.counts.lost, (last.sequence - start + 1) as u64);
        }
        prop_assert_eq!(a.counts.resyncs, 0);
    }
}
