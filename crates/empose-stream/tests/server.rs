//! The server end to end on loopback: the demo walk's sensors replayed with 20%
//! loss (UDP) and whole (TCP) reach the shipped 12-sensor model, and every frame
//! that arrived comes back on the WebSocket as the pose the same estimator
//! gives offline for the same frames; binary clients get the same poses.

use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use empose_body::{BodyModel, Kinematics, Pose};
use empose_model::Estimator;
use empose_motion::MotionClip;
use empose_sensors::RigState;
use empose_stream::replay::{schedule, send};
use empose_stream::server::{BINARY_DROPPED_AT, POSE_MAGIC};
use empose_stream::{serve, AssemblerSettings, Endpoint, Faults, Packet, SensorSample, ServerSettings};

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

fn estimator() -> Estimator {
    Estimator::load(&root().join("assets/models/lgd-rnn-12"), BodyModel::open_default()).unwrap()
}

/// The demo walk's ideal sensor samples, in the checkpoint's sensor order, `n` frames.
fn frames(est: &Estimator, n: usize) -> Vec<Vec<SensorSample>> {
    let clip = MotionClip::read(&root().join("assets/motion/demo-walk.npz")).unwrap();
    let model = &est.model;
    let rig = empose_model::estimator::rig_for(model, &est.config.sensors).unwrap();
    let j = model.num_joints();
    let mut state = RigState::default();
    (0..n.min(clip.frames()))
        .map(|f| {
            let pose = Pose::from_parts(model, &clip.poses[f * j..(f + 1) * j], clip.trans[f], &clip.betas);
            rig.read(model, &pose, &[], &mut state);
            state.readings.iter().enumerate().map(|(i, r)| SensorSample::from_reading(i as u8, r)).collect()
        })
        .collect()
}

/// Starts a server for `seconds` on free loopback ports; its packet and WebSocket addresses.
fn start(
    listen: Endpoint,
    seconds: f64,
    client_queue: usize,
) -> (std::thread::JoinHandle<empose_stream::StreamStats>, Endpoint, String) {
    let (ready_tx, ready_rx) = mpsc::channel();
    let settings = ServerSettings {
        listen,
        ws: Some("127.0.0.1:0".parse().unwrap()),
        assembler: AssemblerSettings { sensors: 12, window: 0, max_wait: Duration::from_millis(20) },
        client_queue,
        duration: Some(Duration::from_secs_f64(seconds)),
        ready: Some(ready_tx),
        record: None,
        view: None,
        vmc: None,
    };
    let server = std::thread::spawn(move || serve(estimator(), settings).unwrap());
    let bound = ready_rx.recv_timeout(Duration::from_secs(20)).unwrap();
    (server, bound.packets, format!("ws://{}", bound.ws.unwrap()))
}

/// The joint positions the estimator gives, streaming, for the frames that were sent.
fn offline(est: &Estimator, frames: &[Vec<SensorSample>], sent: &[u32]) -> Vec<Vec<[f64; 3]>> {
    let mut stream = est.stream().unwrap();
    let mut kin = Kinematics::default();
    sent.iter()
        .map(|&k| {
            let samples = &frames[k as usize];
            let readings: Vec<_> = samples.iter().map(|s| s.reading().unwrap()).collect();
            let pose = stream.push(&readings, &vec![true; readings.len()]).unwrap();
            kin.update(&est.model, &pose);
            kin.positions.iter().map(|p| [p.x, p.y, p.z]).collect()
        })
        .collect()
}

fn read_json<S: std::io::Read + std::io::Write>(ws: &mut tungstenite::WebSocket<S>) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    while let Ok(msg) = ws.read() {
        match msg {
            tungstenite::Message::Text(t) => out.push(serde_json::from_str(&t).unwrap()),
            tungstenite::Message::Close(_) => break,
            _ => {}
        }
    }
    out
}

#[test]
fn poses_of_every_frame_that_arrived_come_back_over_udp_with_loss() {
    let est = estimator();
    let frames = frames(&est, 240);
    let (server, packets, ws_url) = start(Endpoint::Udp("127.0.0.1:0".parse().unwrap()), 4.0, 1024);
    let (mut ws, _) = tungstenite::connect(&ws_url).unwrap();
    let faults = Faults { loss: 0.2, seed: 3, ..Default::default() };
    let (plan, counts) = schedule(&frames, 120.0, 12, &faults);
    assert!(counts.lost > 20 && counts.sent == plan.len() as u64, "{counts:?}");
    let sent: Vec<u32> = plan.iter().map(|p| Packet::decode(&p.bytes).unwrap().sequence).collect();
    send(&plan, packets).unwrap();
    let messages = read_json(&mut ws);
    let stats = server.join().unwrap();
    assert_eq!(messages[0]["type"], "hello");
    assert_eq!(messages[0]["sensors"].as_array().unwrap().len(), 12);
    let poses: Vec<&serde_json::Value> = messages.iter().filter(|m| m["type"] == "pose").collect();
    // Loopback loses nothing: one pose per frame sent, in order, none dropped for this client.
    assert_eq!(poses.len(), sent.len(), "{stats:?}");
    assert_eq!(stats.poses as usize, sent.len());
    assert_eq!((stats.malformed, stats.assembly.late, stats.client_dropped), (0, 0, 0));
    assert_eq!(stats.assembly.lost, (sent.last().unwrap() - sent[0] + 1) as u64 - sent.len() as u64);
    // The estimate is timed within each frame's latency, so its quantiles cannot exceed the latency's.
    let (estimate, latency) = (stats.estimate_us_median.unwrap(), stats.latency_us_median.unwrap());
    assert!(estimate > 0.0 && estimate <= latency, "{stats:?}");
    assert!(stats.estimate_us_p99.unwrap() <= stats.latency_us_p99.unwrap(), "{stats:?}");
    let expected = offline(&est, &frames, &sent);
    for ((msg, want), &seq) in poses.iter().zip(&expected).zip(&sent) {
        assert_eq!(msg["seq"], seq);
        assert_eq!(msg["dropped"], 0);
        let joints = msg["joints"].as_array().unwrap();
        assert_eq!(joints.len(), est.model.num_joints());
        for (got, want) in joints.iter().zip(want) {
            for (a, wa) in want.iter().enumerate() {
                let g = got[a].as_f64().unwrap();
                assert!((g - wa).abs() < 1e-5, "frame {seq}: {g} vs {wa}");
            }
        }
    }
    assert!(stats.latency_us_p99.unwrap() < 1e6);
}

#[test]
fn tcp_packets_and_binary_clients() {
    let est = estimator();
    let frames = frames(&est, 60);
    let (server, packets, ws_url) = start(Endpoint::Tcp("127.0.0.1:0".parse().unwrap()), 3.0, 1024);
    let (mut ws, _) = tungstenite::connect(format!("{ws_url}/?format=binary")).unwrap();
    // Frames split 5 samples a packet, and a garbage byte run between two packets.
    let (mut plan, _) = schedule(&frames, 120.0, 5, &Faults::default());
    plan[7].bytes.splice(0..0, [0xff, 0x00, 0x13]);
    send(&plan, packets).unwrap();
    let mut poses = Vec::new();
    while let Ok(msg) = ws.read() {
        match msg {
            tungstenite::Message::Binary(b) => poses.push(b.to_vec()),
            tungstenite::Message::Close(_) => break,
            _ => {}
        }
    }
    let stats = server.join().unwrap();
    assert_eq!(poses.len(), 60, "{stats:?}");
    assert_eq!(stats.malformed, 3, "one per skipped byte");
    let expected = offline(&est, &frames, &(0..60).collect::<Vec<u32>>());
    let nj = est.model.num_joints();
    for (k, (b, want)) in poses.iter().zip(&expected).enumerate() {
        assert_eq!(b[..4], POSE_MAGIC);
        assert_eq!(u32::from_le_bytes(b[4..8].try_into().unwrap()), k as u32);
        assert_eq!(u32::from_le_bytes(b[BINARY_DROPPED_AT..BINARY_DROPPED_AT + 4].try_into().unwrap()), 0);
        assert_eq!(u16::from_le_bytes(b[28..30].try_into().unwrap()) as usize, nj);
        let (nb, ns) = (u16::from_le_bytes(b[30..32].try_into().unwrap()) as usize, est.config.sensors.len());
        assert_eq!(u16::from_le_bytes(b[22..24].try_into().unwrap()) as usize, ns);
        assert_eq!(b.len(), 32 + 4 * (7 * nj + 3 + nb + 7 * ns));
        let f = |i: usize| f32::from_le_bytes(b[32 + 4 * i..36 + 4 * i].try_into().unwrap()) as f64;
        for (jn, w) in want.iter().enumerate() {
            for (a, wa) in w.iter().enumerate() {
                assert!((f(3 * jn + a) - wa).abs() < 1e-5);
            }
        }
        // The sensors as sent: positions, then unit quaternions.
        let at = 7 * nj + 3 + nb;
        for (s, sample) in frames[k].iter().enumerate() {
            let got = [f(at + 7 * s), f(at + 7 * s + 1), f(at + 7 * s + 2)];
            let want = sample.position.map(f64::from);
            assert!((0..3).all(|a| (got[a] - want[a]).abs() < 1e-5), "sensor {s}: {got:?} against {want:?}");
            let dot: f64 = (0..4).map(|i| f(at + 7 * s + 3 + i) * sample.rotation[i] as f64).sum();
            assert!((dot.abs() - 1.0).abs() < 1e-4, "sensor {s}: rotation off ({dot})");
        }
    }
}

/// A client on a socket with a 16 kB receive buffer: a slow reader's backlog stays at the server.
fn small_client(url: &str) -> tungstenite::WebSocket<std::net::TcpStream> {
    let addr: std::net::SocketAddr = url.trim_start_matches("ws://").parse().unwrap();
    let socket = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    socket.set_recv_buffer_size(16 * 1024).unwrap();
    socket.connect(&addr.into()).unwrap();
    tungstenite::client(url, std::net::TcpStream::from(socket)).unwrap().0
}

#[test]
fn a_slow_client_loses_frames_and_stalls_nothing() {
    let est = estimator();
    let walk = frames(&est, 500);
    let many: Vec<Vec<SensorSample>> = walk.iter().cycle().take(1_200).cloned().collect();
    // Long enough for the estimator and the clients to finish on a loaded machine.
    let (server, packets, ws_url) = start(Endpoint::Udp("127.0.0.1:0".parse().unwrap()), 12.0, 64);
    let slow = {
        let mut ws = small_client(&ws_url);
        std::thread::spawn(move || {
            let mut dropped = Vec::new();
            while let Ok(msg) = ws.read() {
                if let tungstenite::Message::Text(t) = msg {
                    let v: serde_json::Value = serde_json::from_str(&t).unwrap();
                    if v["type"] == "pose" {
                        dropped.push(v["dropped"].as_u64().unwrap_or(0));
                    }
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            dropped
        })
    };
    let fast = {
        let (mut ws, _) = tungstenite::connect(&ws_url).unwrap();
        std::thread::spawn(move || {
            // Only the last drop count is parsed: this client must keep up.
            let (mut poses, mut last) = (0u64, String::new());
            while let Ok(msg) = ws.read() {
                if let tungstenite::Message::Text(t) = msg {
                    if t.contains("\"type\":\"pose\"") {
                        poses += 1;
                        last = t.to_string();
                    }
                }
            }
            let v: serde_json::Value = serde_json::from_str(&last).unwrap_or_default();
            (poses, v["dropped"].as_u64().unwrap_or(0))
        })
    };
    std::thread::sleep(Duration::from_millis(200));
    // 1,200 frames at 240 a second; the slow client reads 50 poses a second.
    let (plan, _) = schedule(&many, 240.0, 12, &Faults::default());
    send(&plan, packets).unwrap();
    let ((fast_poses, fast_dropped), slow) = (fast.join().unwrap(), slow.join().unwrap());
    let stats = server.join().unwrap();
    // The estimator made every pose whatever the clients did; each client got each
    // pose or was told it lost it; the slow one lost most of them.
    assert_eq!((stats.poses, stats.overloaded), (1_200, 0), "{stats:?}");
    assert_eq!(fast_poses + fast_dropped, 1_200, "{stats:?}");
    let told = slow.last().copied().unwrap_or(0);
    // Every pose it was sent was read or counted as lost (the last ones lost are counted only
    // once a later pose reaches it, hence at most).
    assert!(slow.len() < 700 && told > 400 && slow.len() as u64 + told <= 1_200, "{} read, {told} dropped", slow.len());
    assert!(told > 4 * fast_dropped, "slow {told}, fast {fast_dropped}");
    assert!(stats.client_dropped >= told, "{stats:?}");
}

/// A raw HTTP/1.0 GET: status line and body.
fn http_get(addr: std::net::SocketAddr, path: &str) -> (String, Vec<u8>) {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(s, "GET {path} HTTP/1.0\r\nHost: localhost\r\n\r\n").unwrap();
    let mut out = Vec::new();
    s.read_to_end(&mut out).unwrap();
    let split = out.windows(4).position(|w| w == b"\r\n\r\n").expect("a header");
    let head = String::from_utf8_lossy(&out[..split]).to_string();
    (head.lines().next().unwrap_or("").to_string(), out[split + 4..].to_vec())
}

#[test]
fn the_viewer_and_vmc_ride_along() {
    let est = estimator();
    let frames = frames(&est, 40);
    let vmc_in = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    vmc_in.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let (ready_tx, ready_rx) = mpsc::channel();
    let settings = ServerSettings {
        listen: Endpoint::Udp("127.0.0.1:0".parse().unwrap()),
        ws: None,
        assembler: AssemblerSettings { sensors: 12, window: 0, max_wait: Duration::from_millis(20) },
        client_queue: 256,
        duration: Some(Duration::from_secs(3)),
        ready: Some(ready_tx),
        record: None,
        view: Some(empose_stream::View { addr: "127.0.0.1:0".parse().unwrap(), betas: vec![0.0; 10] }),
        vmc: Some(vmc_in.local_addr().unwrap()),
    };
    let server = std::thread::spawn(move || serve(estimator(), settings).unwrap());
    let bound = ready_rx.recv_timeout(Duration::from_secs(20)).unwrap();
    let view = bound.view.expect("a viewer address");
    let ws = bound.ws.expect("a WebSocket opened for the viewer");
    let (status, page) = http_get(view, "/");
    assert!(status.contains("200"), "{status}");
    assert!(String::from_utf8_lossy(&page).contains("/viewer.js"));
    let (status, config) = http_get(view, "/config.json");
    assert!(status.contains("200"));
    let config: serde_json::Value = serde_json::from_slice(&config).unwrap();
    assert_eq!(config["ws_port"], ws.port());
    let (status, glb) = http_get(view, "/body.glb");
    assert!(status.contains("200") && glb.starts_with(b"glTF"), "{status}");
    let (status, three) = http_get(view, "/three/build/three.module.js");
    assert!(status.contains("200") && String::from_utf8_lossy(&three).contains("three.core.js"));
    assert!(http_get(view, "/nothing").0.contains("404"));
    let (status, shaped) = http_get(view, "/body.glb?betas=2.0,-1.5");
    assert!(status.contains("200") && shaped.starts_with(b"glTF") && shaped != glb, "{status}");
    let (status, why) = http_get(view, "/body.glb?betas=1,x");
    assert!(status.contains("400") && String::from_utf8_lossy(&why).contains("'x'"), "{status}");

    let (mut client, _) = tungstenite::connect(format!("ws://{ws}/")).unwrap();
    let hello: serde_json::Value = serde_json::from_str(client.read().unwrap().to_text().unwrap()).unwrap();
    assert_eq!(hello["up_axis"], "y");
    let (plan, _) = schedule(&frames, 120.0, 12, &Faults::default());
    send(&plan, bound.packets).unwrap();
    let mut bundles = 0;
    let mut buf = vec![0u8; 65_536];
    while bundles < 40 {
        let Ok(n) = vmc_in.recv(&mut buf) else { break };
        let (_, packet) = rosc::decoder::decode_udp(&buf[..n]).unwrap();
        assert!(matches!(packet, rosc::OscPacket::Bundle(_)));
        bundles += 1;
    }
    let pose: serde_json::Value = serde_json::from_str(client.read().unwrap().to_text().unwrap()).unwrap();
    assert_eq!(pose["sensor_positions"].as_array().map(Vec::len), Some(12));
    let stats = server.join().unwrap();
    assert_eq!(bundles, 40, "{stats:?}");
    assert_eq!((stats.vmc_sent, stats.vmc_dropped), (40, 0));
}
