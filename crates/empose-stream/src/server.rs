//! `empose stream`: packets in over UDP or TCP, frames assembled, the causal
//! estimator run on each, poses out on a WebSocket (JSON or binary,
//! docs/stream.md). The network and the estimator share one thread (a tokio
//! runtime of one thread): a packet is read, its frame estimated and the pose
//! handed to the clients' tasks without waking another thread, which on a
//! two-core machine took the 99th percentile of the latency from 2.0-2.9 ms to
//! 1.5-1.8 ms in 15-second runs on a quiet host (over ten minutes it was 3.0-3.5
//! ms; docs/stream.md).
//! Poses go out through a broadcast channel that never blocks the estimate, so
//! a viewer that does not read loses frames (counted, and reported to it) and
//! never stalls it. Malformed packets are counted and dropped.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use empose_body::{BodyModel, Kinematics, Pose};
use empose_model::Estimator;
use futures_util::{SinkExt, StreamExt};
use serde::Serialize;
use tokio::io::AsyncReadExt;
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::broadcast;
use tokio_tungstenite::tungstenite::Message;

use crate::assembler::{Assembler, AssemblerSettings, Counts, Frame};
use crate::packet::{Packet, HEADER_LEN};
use crate::record::Recorder;

/// A network endpoint for sensor packets: where a server listens, where `replay` sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    /// One packet per datagram.
    Udp(SocketAddr),
    /// Packets back to back on a stream, each framed by its declared length.
    Tcp(SocketAddr),
}

impl Endpoint {
    /// Parses `udp://HOST:PORT` or `tcp://HOST:PORT`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let (scheme, addr) =
            s.split_once("://").ok_or_else(|| format!("'{s}': expected udp://HOST:PORT or tcp://HOST:PORT"))?;
        let addr: SocketAddr = addr.parse().map_err(|e| format!("'{s}': address '{addr}': {e}"))?;
        match scheme {
            "udp" => Ok(Self::Udp(addr)),
            "tcp" => Ok(Self::Tcp(addr)),
            other => Err(format!("'{s}': scheme '{other}', expected udp or tcp")),
        }
    }
}

/// How a server runs.
#[derive(Debug, Clone)]
pub struct ServerSettings {
    /// Packets in.
    pub listen: Endpoint,
    /// The WebSocket endpoint, if any.
    pub ws: Option<SocketAddr>,
    /// Frame assembly.
    pub assembler: AssemblerSettings,
    /// Poses a WebSocket client may fall behind before it loses frames.
    pub client_queue: usize,
    /// Stop after this long (for benchmarks and tests); `None`: until Ctrl-C.
    pub duration: Option<Duration>,
    /// Told the bound addresses once the server listens (port 0 picks a free one).
    pub ready: Option<mpsc::Sender<Bound>>,
    /// Every packet that arrives is appended to this new file (`record`).
    pub record: Option<std::path::PathBuf>,
    /// The browser viewer, if any (it needs the WebSocket: one is opened when `ws` is `None`).
    pub view: Option<View>,
    /// VMC over OSC to this address, if any (`vmc`).
    pub vmc: Option<SocketAddr>,
}

/// Where the browser viewer is served and the shape its body is drawn in.
#[derive(Debug, Clone)]
pub struct View {
    /// HTTP address of the page.
    pub addr: SocketAddr,
    /// Shape coefficients of the viewer's first mesh (the page then asks for the estimated shape).
    pub betas: Vec<f64>,
}

/// The addresses a server listens on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bound {
    /// Sensor packets.
    pub packets: Endpoint,
    /// The WebSocket endpoint.
    pub ws: Option<SocketAddr>,
    /// The viewer's page.
    pub view: Option<SocketAddr>,
}

/// What a server did, by cause.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StreamStats {
    /// Datagrams or framed packets received.
    pub packets_in: u64,
    /// Packets that did not parse (dropped).
    pub malformed: u64,
    /// Packets dropped because the estimator was behind.
    pub overloaded: u64,
    /// Frame assembly counts.
    pub assembly: Counts,
    /// Poses estimated (one per frame assembled).
    pub poses: u64,
    /// Frames the estimator refused (reported on stderr).
    pub estimator_errors: u64,
    /// Packets written to the recording.
    pub recorded: u64,
    /// WebSocket clients served.
    pub clients: u64,
    /// VMC bundles sent (`--vmc`).
    pub vmc_sent: u64,
    /// VMC bundles the socket refused.
    pub vmc_dropped: u64,
    /// Poses not delivered to a slow client, summed over clients.
    pub client_dropped: u64,
    /// Packet in to pose ready, microseconds: median and 99th percentile.
    pub latency_us_median: Option<f64>,
    /// See `latency_us_median`.
    pub latency_us_p99: Option<f64>,
    /// The estimate alone (`Stream::push`), microseconds: median and 99th
    /// percentile; the rest of the latency is queueing, assembly and threads waking.
    pub estimate_us_median: Option<f64>,
    /// See `estimate_us_median`.
    pub estimate_us_p99: Option<f64>,
}

/// One pose as it goes to clients: the JSON (without its closing brace, so that
/// each client appends its own drop count) and the binary form.
#[derive(Debug, Clone)]
struct PoseMessage {
    json_head: Arc<str>,
    binary: Arc<[u8]>,
}

/// The first message on every connection: what the poses that follow mean.
#[derive(Debug, Serialize)]
struct Hello<'a> {
    r#type: &'static str,
    joint_names: &'a [String],
    parents: Vec<i64>,
    sensors: &'a [String],
    shape_dims: usize,
    up_axis: &'static str,
}

#[derive(Debug, Serialize)]
struct PoseJson<'a> {
    r#type: &'static str,
    seq: u32,
    timestamp_us: u64,
    latency_us: u64,
    complete: bool,
    sensors_present: usize,
    joints: &'a [[f32; 3]],
    rotations: &'a [[f32; 4]],
    root_translation: [f32; 3],
    betas: &'a [f64],
    sensor_positions: &'a [Option<[f32; 3]>],
    sensor_rotations: &'a [Option<[f32; 4]>],
}

/// Bytes the kernel may hold for a WebSocket client (SO_SNDBUF).
pub const CLIENT_SEND_BUFFER: usize = 64 * 1024;

/// The magic of a binary pose message.
pub const POSE_MAGIC: [u8; 4] = *b"EMPO";
/// Byte offset of the per-client drop count in a binary pose message.
pub const BINARY_DROPPED_AT: usize = 24;

fn messages(model: &BodyModel, frame: &Frame, pose: &Pose, kin: &Kinematics, latency_us: u64) -> PoseMessage {
    // Straight from the axis-angle the estimator gave (no iterative matrix-to-quaternion per joint).
    let quats: Vec<[f32; 4]> = pose
        .rotations
        .iter()
        .map(|r| {
            let q = nalgebra::UnitQuaternion::from_scaled_axis(*r);
            [q.w as f32, q.i as f32, q.j as f32, q.k as f32]
        })
        .collect();
    let joints: Vec<[f32; 3]> = kin.positions.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect();
    let t = [pose.trans.x as f32, pose.trans.y as f32, pose.trans.z as f32];
    // The readings as measured (before any subject offsets): where the sensors are, for viewers.
    let (sensor_positions, sensor_rotations): (Vec<_>, Vec<_>) = frame
        .readings
        .iter()
        .zip(&frame.mask)
        .map(|(r, &present)| {
            if !present {
                return (None, None);
            }
            let q =
                nalgebra::UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(r.rotation));
            let p = r.position;
            (Some([p.x as f32, p.y as f32, p.z as f32]), Some([q.w as f32, q.i as f32, q.j as f32, q.k as f32]))
        })
        .unzip();
    let json = serde_json::to_string(&PoseJson {
        r#type: "pose",
        seq: frame.sequence,
        timestamp_us: frame.timestamp_us,
        latency_us,
        complete: frame.complete,
        sensors_present: frame.mask.iter().filter(|&&m| m).count(),
        joints: &joints,
        rotations: &quats,
        root_translation: t,
        betas: &pose.betas,
        sensor_positions: &sensor_positions,
        sensor_rotations: &sensor_rotations,
    })
    .unwrap_or_default();
    let json_head: Arc<str> = Arc::from(json.strip_suffix('}').unwrap_or(&json));
    let (nj, nb) = (model.num_joints(), pose.betas.len());
    let ns = sensor_positions.len();
    let mut b = Vec::with_capacity(32 + 4 * (7 * nj + 3 + nb + 7 * ns));
    b.extend_from_slice(&POSE_MAGIC);
    b.extend_from_slice(&frame.sequence.to_le_bytes());
    b.extend_from_slice(&frame.timestamp_us.to_le_bytes());
    b.extend_from_slice(&(latency_us.min(u32::MAX as u64) as u32).to_le_bytes());
    b.extend_from_slice(&[u8::from(frame.complete), frame.mask.iter().filter(|&&m| m).count() as u8]);
    b.extend_from_slice(&(ns as u16).to_le_bytes());
    b.extend_from_slice(&0u32.to_le_bytes()); // dropped, set per client
    b.extend_from_slice(&(nj as u16).to_le_bytes());
    b.extend_from_slice(&(nb as u16).to_le_bytes());
    for v in joints.iter().flatten().chain(quats.iter().flatten()).chain(&t) {
        b.extend_from_slice(&v.to_le_bytes());
    }
    for v in &pose.betas {
        b.extend_from_slice(&(*v as f32).to_le_bytes());
    }
    for (p, q) in sensor_positions.iter().zip(&sensor_rotations) {
        let values = p.unwrap_or([f32::NAN; 3]).into_iter().chain(q.unwrap_or([f32::NAN; 4]));
        for v in values {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    PoseMessage { json_head, binary: Arc::from(b) }
}

enum Input {
    Packet(Packet, Duration),
}

/// What wakes the estimate: a packet, the clock, or the end (time is up, or
/// every ingest task has ended).
enum Event {
    Packet(Packet, Duration),
    Tick,
    End,
}

#[derive(Default)]
struct Shared {
    packets_in: AtomicU64,
    malformed: AtomicU64,
    overloaded: AtomicU64,
    clients: AtomicU64,
    client_dropped: AtomicU64,
}

/// Runs a server until `settings.duration` passes (or forever); what it did.
/// `estimator` carries the subject's offsets already (`Estimator::with_offsets`).
pub fn serve(estimator: Estimator, settings: ServerSettings) -> Result<StreamStats, String> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("starting the network runtime: {e}"))?;
    let epoch = Instant::now();
    let shared = Arc::new(Shared::default());
    let (tx, rx) = tokio::sync::mpsc::channel::<Input>(4096);
    let (poses, _) = broadcast::channel::<PoseMessage>(settings.client_queue.max(1));
    let hello = serde_json::to_string(&Hello {
        r#type: "hello",
        joint_names: &estimator.model.joint_names,
        parents: estimator.model.parents.iter().map(|p| p.map_or(-1, |v| v as i64)).collect(),
        sensors: &estimator.config.sensors,
        shape_dims: estimator.model.shape_dims,
        up_axis: estimator.model.up_axis.name(),
    })
    .unwrap_or_default();
    let site_model = settings.view.as_ref().map(|_| Arc::new(estimator.model.clone()));
    let assembly: AssemblyReport = Arc::new(Mutex::new(Report::default()));
    let recorder = match &settings.record {
        Some(path) => Some(Recorder::create(path, &estimator.config.sensors).map_err(|e| e.to_string())?),
        None => None,
    };
    let vmc = match settings.vmc {
        Some(to) => {
            let rig = crate::vmc::VmcRig::new(&estimator.model, settings.view.as_ref().map_or(&[][..], |v| &v.betas))?;
            Some(crate::vmc::VmcSender::new(rig, to)?)
        }
        None => None,
    };
    let sinks = Sinks { recorder, vmc };
    let result: Result<(), String> = runtime.block_on(async {
        let (ingest, packets) = {
            let (tx, shared) = (tx.clone(), shared.clone());
            match settings.listen {
                Endpoint::Udp(addr) => {
                    let socket = UdpSocket::bind(addr).await.map_err(|e| format!("udp://{addr}: {e}"))?;
                    let bound = Endpoint::Udp(socket.local_addr().map_err(|e| e.to_string())?);
                    (tokio::spawn(udp_loop(socket, tx, shared, epoch)), bound)
                }
                Endpoint::Tcp(addr) => {
                    let listener = TcpListener::bind(addr).await.map_err(|e| format!("tcp://{addr}: {e}"))?;
                    let bound = Endpoint::Tcp(listener.local_addr().map_err(|e| e.to_string())?);
                    (tokio::spawn(tcp_accept_loop(listener, tx, shared, epoch)), bound)
                }
            }
        };
        // The viewer needs a WebSocket: on its own host, a free port, when none was asked for.
        let ws_wanted = settings.ws.or(settings.view.as_ref().map(|v| SocketAddr::new(v.addr.ip(), 0)));
        let (ws, ws_addr) = match ws_wanted {
            Some(addr) => {
                let listener = TcpListener::bind(addr).await.map_err(|e| format!("ws {addr}: {e}"))?;
                let bound = listener.local_addr().map_err(|e| e.to_string())?;
                let hello = Arc::from(hello.as_str());
                (Some(tokio::spawn(ws_accept_loop(listener, poses.clone(), hello, shared.clone()))), Some(bound))
            }
            None => (None, None),
        };
        let (view, view_addr) = match (&settings.view, &site_model, ws_addr) {
            (Some(v), Some(model), Some(ws)) => {
                let listener = TcpListener::bind(v.addr).await.map_err(|e| format!("view {}: {e}", v.addr))?;
                let bound = listener.local_addr().map_err(|e| e.to_string())?;
                let site = crate::view::Site { model: model.clone(), betas: v.betas.clone(), ws_port: ws.port() };
                (Some(tokio::spawn(crate::view::serve_view(listener, site))), Some(bound))
            }
            _ => (None, None),
        };
        if let Some(ready) = &settings.ready {
            let _ = ready.send(Bound { packets, ws: ws_addr, view: view_addr });
        }
        // Only the ingest tasks hold senders: when they end, the estimate sees the channel close.
        drop(tx);
        let stop = async {
            match settings.duration {
                Some(d) => tokio::time::sleep(d).await,
                None => {
                    let _ = tokio::signal::ctrl_c().await;
                }
            }
        };
        estimate_loop(&estimator, settings.assembler, rx, &poses, epoch, &assembly, sinks, stop).await;
        ingest.abort();
        for task in [ws, view].into_iter().flatten() {
            task.abort();
        }
        Ok(())
    });
    drop(runtime);
    result?;
    let report = assembly.lock().map(|g| g.clone()).unwrap_or_default();
    let (counts, poses_done, errors, recorded) = (report.counts, report.poses, report.errors, report.recorded);
    let pick = |q: f64| report.latency.quantile(q);
    Ok(StreamStats {
        packets_in: shared.packets_in.load(Ordering::Relaxed),
        malformed: shared.malformed.load(Ordering::Relaxed),
        overloaded: shared.overloaded.load(Ordering::Relaxed),
        assembly: counts,
        poses: poses_done,
        estimator_errors: errors,
        recorded,
        clients: shared.clients.load(Ordering::Relaxed),
        vmc_sent: report.vmc_sent,
        vmc_dropped: report.vmc_dropped,
        client_dropped: shared.client_dropped.load(Ordering::Relaxed),
        latency_us_median: pick(0.5),
        latency_us_p99: pick(0.99),
        estimate_us_median: report.estimate.quantile(0.5),
        estimate_us_p99: report.estimate.quantile(0.99),
    })
}

/// Latencies in 10-microsecond bins up to 100 ms (and one bin past it): fixed
/// memory however long the server runs.
#[derive(Debug, Clone)]
struct Histogram {
    bins: Vec<u64>,
}

impl Default for Histogram {
    fn default() -> Self {
        Self { bins: vec![0; 10_001] }
    }
}

impl Histogram {
    fn add(&mut self, us: u64) {
        let last = self.bins.len() - 1;
        self.bins[((us / 10) as usize).min(last)] += 1;
    }

    /// The `q` quantile, microseconds (the bin's centre), or `None` when empty.
    fn quantile(&self, q: f64) -> Option<f64> {
        let total: u64 = self.bins.iter().sum();
        if total == 0 {
            return None;
        }
        let rank = ((total - 1) as f64 * q).round() as u64;
        let mut seen = 0;
        self.bins
            .iter()
            .position(|&n| {
                seen += n;
                seen > rank
            })
            .map(|b| b as f64 * 10.0 + 5.0)
    }
}

/// The estimator thread's figures, shared with the server for its final report.
#[derive(Debug, Clone, Default)]
struct Report {
    counts: Counts,
    poses: u64,
    errors: u64,
    recorded: u64,
    vmc_sent: u64,
    vmc_dropped: u64,
    latency: Histogram,
    estimate: Histogram,
}

type AssemblyReport = Arc<Mutex<Report>>;

/// Where the estimator thread writes besides the WebSocket clients.
struct Sinks {
    recorder: Option<Recorder>,
    vmc: Option<crate::vmc::VmcSender>,
}

/// The estimate, on the network's thread until `stop` resolves: frames from
/// packets, a pose per frame, out to the clients.
#[allow(clippy::too_many_arguments)]
async fn estimate_loop(
    estimator: &Estimator,
    settings: AssemblerSettings,
    mut rx: tokio::sync::mpsc::Receiver<Input>,
    poses: &broadcast::Sender<PoseMessage>,
    epoch: Instant,
    report: &AssemblyReport,
    sinks: Sinks,
    stop: impl std::future::Future<Output = ()>,
) {
    let Sinks { mut recorder, mut vmc } = sinks;
    let mut assembler = Assembler::new(settings);
    let Ok(mut stream) = estimator.stream() else { return };
    let mut kin = Kinematics::default();
    let mut report_here = Report::default();
    let mut published = Instant::now();
    // Frames waiting for late packets are let go on time, whether or not packets come.
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(stop);
    loop {
        // Stop first, so that a flood of packets cannot hold the server past it
        // (a push lets stale frames go too, so ticks may wait).
        let event = tokio::select! {
            biased;
            _ = &mut stop => Event::End,
            input = rx.recv() => input.map_or(Event::End, |Input::Packet(p, at)| Event::Packet(p, at)),
            _ = tick.tick() => Event::Tick,
        };
        let (frames, last) = match event {
            Event::Packet(p, at) => {
                if let Some(r) = &mut recorder {
                    // Written before it is estimated: what arrived is kept even if the estimate fails.
                    if let Err(e) = r.append(at, &p.encode()) {
                        eprintln!("recording stopped: {e}");
                        recorder = None;
                    }
                }
                (assembler.push(&p, at), false)
            }
            Event::Tick => (assembler.tick(epoch.elapsed()), false),
            Event::End => (assembler.finish(), true),
        };
        for frame in frames {
            let started = Instant::now();
            match stream.push(&frame.readings, &frame.mask) {
                Ok(pose) => {
                    report_here.estimate.add(started.elapsed().as_micros() as u64);
                    kin.update(&estimator.model, &pose);
                    let latency = epoch.elapsed().saturating_sub(frame.arrived).as_micros() as u64;
                    let _ = poses.send(messages(&estimator.model, &frame, &pose, &kin, latency));
                    if let Some(v) = &mut vmc {
                        v.send(&kin, epoch.elapsed().as_secs_f32());
                    }
                    report_here.latency.add(latency);
                    report_here.poses += 1;
                }
                Err(e) => {
                    report_here.errors += 1;
                    if report_here.errors <= 10 {
                        eprintln!("frame {}: {e}", frame.sequence);
                    }
                }
            }
        }
        if let Some(r) = &mut recorder {
            let flushed = if last { r.flush() } else { r.flush_if_due() };
            if let Err(e) = flushed {
                eprintln!("recording stopped: {e}");
                recorder = None;
            }
            report_here.recorded = recorder.as_ref().map_or(report_here.recorded, |r| r.packets);
        }
        // The shared copy is for the final report and progress: a tenth of a second old at most.
        if last || published.elapsed() >= Duration::from_millis(100) {
            report_here.counts = assembler.counts;
            if let Some(v) = &vmc {
                (report_here.vmc_sent, report_here.vmc_dropped) = (v.sent, v.dropped);
            }
            if let Ok(mut r) = report.lock() {
                r.clone_from(&report_here);
            }
            published = Instant::now();
        }
        if last {
            return;
        }
    }
}

fn offer(tx: &tokio::sync::mpsc::Sender<Input>, shared: &Shared, bytes: &[u8], epoch: Instant) {
    shared.packets_in.fetch_add(1, Ordering::Relaxed);
    match Packet::decode(bytes) {
        Ok(p) => {
            if tx.try_send(Input::Packet(p, epoch.elapsed())).is_err() {
                shared.overloaded.fetch_add(1, Ordering::Relaxed);
            }
        }
        Err(_) => {
            shared.malformed.fetch_add(1, Ordering::Relaxed);
        }
    }
}

async fn udp_loop(socket: UdpSocket, tx: tokio::sync::mpsc::Sender<Input>, shared: Arc<Shared>, epoch: Instant) {
    let mut buf = vec![0u8; 65_536];
    while let Ok((n, _)) = socket.recv_from(&mut buf).await {
        offer(&tx, &shared, &buf[..n], epoch);
    }
}

async fn tcp_accept_loop(
    listener: TcpListener,
    tx: tokio::sync::mpsc::Sender<Input>,
    shared: Arc<Shared>,
    epoch: Instant,
) {
    while let Ok((conn, _)) = listener.accept().await {
        tokio::spawn(tcp_loop(conn, tx.clone(), shared.clone(), epoch));
    }
}

/// Packets back to back on one connection: a bad header costs one byte, then the reader looks again.
async fn tcp_loop(mut conn: TcpStream, tx: tokio::sync::mpsc::Sender<Input>, shared: Arc<Shared>, epoch: Instant) {
    let mut buf: Vec<u8> = Vec::with_capacity(8192);
    let mut chunk = vec![0u8; 8192];
    loop {
        while buf.len() >= HEADER_LEN {
            match Packet::declared_len(&buf) {
                Ok(len) if buf.len() >= len => {
                    offer(&tx, &shared, &buf[..len], epoch);
                    buf.drain(..len);
                }
                Ok(_) => break,
                Err(_) => {
                    shared.malformed.fetch_add(1, Ordering::Relaxed);
                    buf.drain(..1);
                }
            }
        }
        match conn.read(&mut chunk).await {
            Ok(0) | Err(_) => return,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
        }
    }
}

async fn ws_accept_loop(
    listener: TcpListener,
    poses: broadcast::Sender<PoseMessage>,
    hello: Arc<str>,
    shared: Arc<Shared>,
) {
    while let Ok((conn, _)) = listener.accept().await {
        let (rx, hello, shared) = (poses.subscribe(), hello.clone(), shared.clone());
        tokio::spawn(ws_client(conn, rx, hello, shared));
    }
}

/// One WebSocket client: `?format=binary` in the request path asks for binary poses.
async fn ws_client(conn: TcpStream, mut rx: broadcast::Receiver<PoseMessage>, hello: Arc<str>, shared: Arc<Shared>) {
    let _ = conn.set_nodelay(true);
    // A small send buffer: a client that stops reading is noticed within a few
    // dozen poses, instead of after megabytes of them queued in the kernel.
    let _ = socket2::SockRef::from(&conn).set_send_buffer_size(CLIENT_SEND_BUFFER);
    let binary = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = binary.clone();
    let callback = move |req: &tokio_tungstenite::tungstenite::handshake::server::Request,
                         resp: tokio_tungstenite::tungstenite::handshake::server::Response| {
        let query = req.uri().query().unwrap_or("");
        flag.store(query.split('&').any(|kv| kv == "format=binary"), Ordering::Relaxed);
        Ok(resp)
    };
    let Ok(ws) = tokio_tungstenite::accept_hdr_async(conn, callback).await else { return };
    shared.clients.fetch_add(1, Ordering::Relaxed);
    let binary = binary.load(Ordering::Relaxed);
    let (mut sink, mut incoming) = ws.split();
    if sink.send(Message::text(hello.to_string())).await.is_err() {
        return;
    }
    let mut dropped: u64 = 0;
    loop {
        tokio::select! {
            msg = rx.recv() => match msg {
                Ok(m) => {
                    let out = if binary {
                        let mut b = m.binary.to_vec();
                        b[BINARY_DROPPED_AT..BINARY_DROPPED_AT + 4]
                            .copy_from_slice(&(dropped.min(u32::MAX as u64) as u32).to_le_bytes());
                        Message::binary(b)
                    } else {
                        Message::text(format!("{},\"dropped\":{dropped}}}", m.json_head))
                    };
                    if sink.send(out).await.is_err() {
                        return;
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    dropped += n;
                    shared.client_dropped.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => return,
            },
            incoming_msg = incoming.next() => match incoming_msg {
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return,
                Some(Ok(_)) => {}
            },
        }
    }
}
