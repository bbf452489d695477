//! Stream recordings: what was written reads back as the frames that were sent
//! (lost ones present and masked), a file cut at any byte reads up to the cut,
//! a corrupted record stops the reader with its offset, and nothing is overwritten.

use empose_body::{Mat3, Vec3};
use empose_sensors::SensorReading;
use empose_stream::record::{read, Recorder};
use empose_stream::replay::schedule;
use empose_stream::{Faults, Packet, SensorSample};

fn frames(n: usize, sensors: usize) -> Vec<Vec<SensorSample>> {
    (0..n)
        .map(|k| {
            (0..sensors)
                .map(|i| {
                    let r = SensorReading {
                        position: Vec3::new(k as f64 * 0.01, i as f64 * 0.1, 1.0),
                        rotation: Mat3::from(nalgebra::Rotation3::from_euler_angles(
                            0.01 * k as f64,
                            0.2,
                            -0.1 * i as f64,
                        )),
                    };
                    SensorSample::from_reading(i as u8, &r)
                })
                .collect()
        })
        .collect()
}

fn names(s: usize) -> Vec<String> {
    (0..s).map(|i| format!("s{i}")).collect()
}

/// Writes `frames` split 2 samples a packet with 10% loss; the file and the frames sent (some packet arrived).
fn write(dir: &std::path::Path, frames: &[Vec<SensorSample>]) -> (std::path::PathBuf, Vec<u32>) {
    let path = dir.join("live.emrec");
    let mut rec = Recorder::create(&path, &names(frames[0].len())).unwrap();
    let (plan, _) = schedule(frames, 100.0, 2, &Faults { loss: 0.1, seed: 5, ..Default::default() });
    let mut arrived: Vec<u32> = Vec::new();
    for p in &plan {
        rec.append(p.at, &p.bytes).unwrap();
        arrived.push(Packet::decode(&p.bytes).unwrap().sequence);
    }
    rec.flush().unwrap();
    arrived.dedup();
    (path, arrived)
}

#[test]
fn a_recording_reads_back_as_the_frames_sent() {
    let dir = tempfile::tempdir().unwrap();
    let sent = frames(50, 6);
    let (path, arrived) = write(dir.path(), &sent);
    let back = read(&path).unwrap();
    assert_eq!(back.stopped, None);
    let rec = &back.recording;
    assert_eq!(rec.sensor_names, names(6));
    let (first, last) = (arrived[0] as usize, *arrived.last().unwrap() as usize);
    assert_eq!(rec.timestamps.len(), last - first + 1, "every frame from the first to the last, lost ones too");
    for (f, t) in rec.timestamps.iter().enumerate() {
        assert!((t - f as f64 * 0.01).abs() < 1e-6, "frame {f} at {t} s");
    }
    let mut missing = 0;
    for f in 0..rec.timestamps.len() {
        for (i, sample) in sent[first + f].iter().enumerate() {
            let k = f * 6 + i;
            if rec.mask[k] {
                let want = sample.reading().unwrap();
                assert!((rec.readings[k].position - want.position).norm() < 1e-6);
                assert!((rec.readings[k].rotation - want.rotation).norm() < 1e-6);
            } else {
                missing += 1;
            }
        }
    }
    // 10% of the 2-sample packets lost: about a tenth of the samples missing.
    let frac = missing as f64 / rec.mask.len() as f64;
    assert!(frac > 0.03 && frac < 0.2, "{frac}");
}

#[test]
fn a_file_cut_anywhere_reads_up_to_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = write(dir.path(), &frames(20, 4));
    let whole = std::fs::read(&path).unwrap();
    let full = read(&path).unwrap();
    let (mut previous, mut clean_ends) = (0, 0);
    // Every cut through the last few records (as a kill -9 between flushes leaves it).
    for cut in (whole.len() - 300)..whole.len() {
        std::fs::write(&path, &whole[..cut]).unwrap();
        let part = read(&path).unwrap();
        // A cut between two records is a clean end; anywhere else it is reported.
        match part.stopped.as_deref() {
            None => clean_ends += 1,
            Some(s) => assert!(s.contains("cut short"), "cut at {cut}: {s}"),
        }
        assert!(part.packets < full.packets && part.packets >= previous);
        previous = part.packets;
        let n = part.recording.mask.len().min(full.recording.mask.len());
        // What was read is what the whole file holds, but for the last frames' missing parts.
        let agree = (0..n.saturating_sub(4 * 4)).all(|k| !part.recording.mask[k] || full.recording.mask[k]);
        assert!(agree, "cut at {cut}");
    }
    // 104-byte records (2 samples a packet): 2 or 3 boundaries in 300 bytes.
    assert!((2..=3).contains(&clean_ends), "{clean_ends}");
    // A flipped byte inside a record: the reader stops there and names the offset.
    let mut bad = whole.clone();
    let at = whole.len() - 40;
    bad[at] ^= 0x55;
    std::fs::write(&path, &bad).unwrap();
    let r = read(&path).unwrap();
    assert!(r.stopped.as_deref().is_some_and(|s| s.contains("checksum") && s.contains("byte")), "{:?}", r.stopped);
}

#[test]
fn bad_files_are_named_and_nothing_is_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.emrec");
    std::fs::write(&path, b"PK\x03\x04 an npz").unwrap();
    let err = read(&path).unwrap_err().to_string();
    assert!(err.contains("x.emrec") && err.contains("not a stream recording"), "{err}");
    let err = Recorder::create(&path, &names(2)).err().unwrap().to_string();
    assert!(err.contains("x.emrec"), "{err}");
    assert_eq!(std::fs::read(&path).unwrap(), b"PK\x03\x04 an npz", "the existing file is untouched");
    let mut header = empose_stream::record::MAGIC.to_vec();
    header.extend_from_slice(b"{\"sensors\": []}\n");
    std::fs::write(&path, &header).unwrap();
    let err = read(&path).unwrap_err().to_string();
    assert!(err.contains("'sensors' lists 0 sensors"), "{err}");
}
