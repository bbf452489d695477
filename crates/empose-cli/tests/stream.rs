//! `empose stream` and `empose replay` as a user runs them: a recording replayed
//! to a server that records what arrives, the server killed with SIGKILL, and
//! the recording it leaves read by `infer` (a crash loses at most the last flush);
//! bad endpoints and fault values refused by flag.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{empose, json, simulated_recording};

const SHIPPED_12: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/models/lgd-rnn-12");

#[test]
fn a_killed_server_leaves_a_recording_that_infer_reads() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulated_recording(dir.path());
    let live = dir.path().join("live.emrec");
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let listen = format!("udp://127.0.0.1:{port}");
    let mut server = Command::new(env!("CARGO_BIN_EXE_empose"))
        .args(["stream", "--checkpoint", SHIPPED_12, "--listen", &listen, "--record", live.to_str().unwrap()])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until it listens.
    let mut lines = BufReader::new(server.stderr.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    assert!(first.contains("sensor packets on"), "{first}");
    let sent = json(&["replay", rec.to_str().unwrap(), "--to", &listen, "--loss", "0.1", "--json"]);
    let packets = sent["counts"]["sent"].as_u64().unwrap();
    // Longer than the recorder's flush interval, then no chance to clean up.
    std::thread::sleep(Duration::from_millis(900));
    server.kill().unwrap();
    server.wait().unwrap();
    let out = dir.path().join("clip.npz");
    let inferred = json(&[
        "infer",
        "--checkpoint",
        SHIPPED_12,
        "--input",
        live.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--causal",
        "--json",
    ]);
    let frames = inferred["frames"].as_u64().unwrap();
    let total = sent["counts"]["frames"].as_u64().unwrap();
    // From the first frame that arrived to the last, lost ones included (masked).
    assert!(frames + 20 >= total && frames <= total, "{frames} poses from {packets} packets of {total} frames");
    // eval refuses it by name: there is no truth to score against.
    let (ok, _, err) = empose(&["eval", "--checkpoint", SHIPPED_12, "--data", live.to_str().unwrap()]);
    assert!(!ok && err.contains("no ground truth"), "{err}");
    // The recording is not overwritten by a second server.
    let (ok, _, err) = empose(&[
        "stream",
        "--checkpoint",
        SHIPPED_12,
        "--listen",
        &listen,
        "--record",
        live.to_str().unwrap(),
        "--seconds",
        "1",
    ]);
    assert!(!ok && err.contains("live.emrec"), "{err}");
}

#[test]
fn bad_endpoints_and_faults_are_refused_by_flag() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulated_recording(dir.path());
    let r = rec.to_str().unwrap();
    for (args, needle) in [
        (vec!["replay", r, "--to", "http://127.0.0.1:1"], "--to"),
        (vec!["replay", r, "--to", "udp://nowhere"], "--to"),
        (vec!["replay", r, "--to", "udp://127.0.0.1:9", "--loss", "1.5"], "--loss"),
        (vec!["replay", r, "--to", "udp://127.0.0.1:9", "--rate", "0"], "--rate"),
        (vec!["stream", "--checkpoint", SHIPPED_12, "--listen", "127.0.0.1:9"], "--listen"),
        (vec!["stream", "--checkpoint", SHIPPED_12, "--listen", "udp://127.0.0.1:0", "--ws", "x"], "--ws"),
        (vec!["stream", "--listen", "udp://127.0.0.1:0", "--f16", "--int8"], "--int8"),
    ] {
        let (ok, _, err) = empose(&args);
        assert!(!ok && err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn bench_stream_poses_every_frame_that_arrived() {
    let v = json(&["bench", "stream", "--seconds", "1", "--json"]);
    for run in ["clean", "lossy"] {
        let r = &v[run];
        assert_eq!(r["every_arrived_frame_posed"], true, "{run}: {r}");
        assert_eq!(r["server"]["poses"], r["server"]["assembly"]["frames"], "{run}: {r}");
        assert!(r["end_to_end_ms"]["p99"].as_f64().is_some_and(|p| p > 0.0), "{run}: {r}");
    }
    assert_eq!(v["clean"]["poses_received"], 120);
    // int8 unless asked, as `stream`, as the estimator holds them.
    assert_eq!(v["weights"], "int8");
    assert_eq!(v["lossy"]["weights"], "int8");
    assert!(v["lossy"]["server"]["assembly"]["lost"].as_u64().unwrap() > 5);
}

#[test]
fn bench_stream_serves_a_checkpoint_with_its_own_sensors() {
    let six = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/models/lgd-rnn-6");
    let v = json(&["bench", "stream", "--seconds", "0.5", "--checkpoint", six, "--json"]);
    for run in ["clean", "lossy"] {
        let r = &v[run];
        assert_eq!(r["sensors"], 6, "{run}: {r}");
        assert_eq!(r["every_arrived_frame_posed"], true, "{run}: {r}");
    }
    assert_eq!(v["clean"]["poses_received"], 60);
    let (ok, _, err) = empose(&["bench", "stream", "--seconds", "0.5", "--checkpoint", "/nonexistent/model"]);
    assert!(!ok && err.contains("/nonexistent/model"), "{err}");
}

#[test]
fn stream_runs_int8_weights_unless_f16_is_asked() {
    for (extra, weights) in [(None, "int8"), (Some("--f16"), "f16")] {
        let mut args = vec!["stream", "--listen", "udp://127.0.0.1:0", "--seconds", "0.2", "--json"];
        args.extend(extra);
        let v = json(&args);
        assert_eq!(v["weights"], weights, "{args:?}: {v}");
    }
}

#[test]
fn stream_leaves_out_the_steps_on_complete_frames_unless_asked() {
    // The shipped 12-sensor model runs 4 learned steps, 8 where every sensor is present.
    for (extra, complete) in [(None, 4), (Some("--complete-steps"), 8)] {
        let mut args = vec!["stream", "--listen", "udp://127.0.0.1:0", "--seconds", "0.2", "--json"];
        args.extend(extra);
        let v = json(&args);
        assert_eq!(v["lgd_steps"]["every_frame"], 4, "{args:?}: {v}");
        assert_eq!(v["lgd_steps"]["complete_frames"], complete, "{args:?}: {v}");
    }
    let v = json(&["bench", "stream", "--seconds", "0.2", "--json"]);
    assert_eq!(v["clean"]["lgd_steps"]["complete_frames"], 4, "bench stream runs as stream does: {v}");
}
