//! The browser viewer as a user opens it: `empose stream --view` fed by `empose
//! replay --demo`, the page loaded in headless Chromium (driven over the
//! DevTools protocol). It must connect, receive poses, pose the skinned mesh so
//! that its bones sit on the server's joints, and draw the body: the screenshot
//! must show skin-coloured pixels in a standing person's outline, not a blank
//! canvas. Needs Chromium (`chromium`, or the binary in `EMPOSE_CHROMIUM`): skipped
//! with a message without it, unless `EMPOSE_REQUIRE_BROWSER=1` (`.ci/run` sets it).

use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine;
use serde_json::{json, Value};

fn chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("EMPOSE_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    ["chromium", "chromium-browser", "google-chrome", "google-chrome-stable"]
        .iter()
        .flat_map(|n| std::env::split_paths(&path).map(move |d| d.join(n)))
        .find(|p| p.is_file())
}

/// Children killed however the test ends.
struct Kill(Vec<Child>);

impl Drop for Kill {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A GET to Chromium's DevTools HTTP endpoint, which keeps the connection open: read by Content-Length.
fn http_get(addr: &str, path: &str) -> std::io::Result<String> {
    let mut s = std::net::TcpStream::connect(addr)?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\n\r\n")?;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 65536];
    let (head, mut body) = loop {
        let n = s.read(&mut chunk)?;
        if n == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        buf.extend_from_slice(&chunk[..n]);
        if let Some(at) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break (String::from_utf8_lossy(&buf[..at]).to_string(), buf[at + 4..].to_vec());
        }
    };
    let len = head
        .lines()
        .find_map(|l| l.to_ascii_lowercase().strip_prefix("content-length:").map(|v| v.trim().parse::<usize>()))
        .and_then(Result::ok)
        .unwrap_or(0);
    while body.len() < len {
        let n = s.read(&mut chunk)?;
        if n == 0 {
            break;
        }
        body.extend_from_slice(&chunk[..n]);
    }
    Ok(String::from_utf8_lossy(&body).to_string())
}

/// A DevTools session on one page.
struct Cdp {
    ws: tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<std::net::TcpStream>>,
    next: u64,
}

impl Cdp {
    fn call(&mut self, method: &str, params: Value) -> Value {
        self.next += 1;
        let id = self.next;
        self.ws
            .send(tungstenite::Message::text(json!({"id": id, "method": method, "params": params}).to_string()))
            .unwrap();
        loop {
            let msg = self.ws.read().unwrap();
            let Ok(text) = msg.to_text() else { continue };
            let v: Value = serde_json::from_str(text).unwrap();
            if v["id"] == id {
                assert!(v.get("error").is_none(), "{method}: {v}");
                return v["result"].clone();
            }
        }
    }

    fn eval(&mut self, expression: &str) -> Value {
        let r = self.call("Runtime.evaluate", json!({"expression": expression, "returnByValue": true}));
        r["result"]["value"].clone()
    }
}

/// The mesh on screen against the model's own skinning of the pose and shape on
/// screen (with glTF's four weights per vertex): every 97th vertex within 1 mm.
/// Vertices off the bones' axes see a wrong twist, which joint positions and
/// bone directions do not.
fn drawn_mesh_is_the_models(cdp: &mut Cdp) {
    use empose_body::gltf::{top_influences, MAX_INFLUENCES};
    use empose_body::{BodyModel, Kinematics, Pose, Vec3};
    let m = BodyModel::open_default();
    let ids: Vec<usize> = (0..m.num_vertices()).step_by(97).collect();
    let v = cdp.eval(&format!("JSON.stringify(empose.view.drawn({ids:?}))"));
    let d: Value = serde_json::from_str(v.as_str().expect("a drawn pose")).unwrap();
    let f = |v: &Value| v.as_f64().unwrap();
    let rotations: Vec<Vec3> = d["rotations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|q| {
            let q = nalgebra::Quaternion::new(f(&q[0]), f(&q[1]), f(&q[2]), f(&q[3]));
            nalgebra::UnitQuaternion::from_quaternion(q).scaled_axis()
        })
        .collect();
    let t = &d["root_translation"];
    let betas: Vec<f64> = d["betas"].as_array().map_or_else(Vec::new, |b| b.iter().map(f).collect());
    let pose = Pose::from_parts(&m, &rotations, Vec3::new(f(&t[0]), f(&t[1]), f(&t[2])), &betas);
    let kin = Kinematics::new(&m, &pose);
    let mut worst: f64 = 0.0;
    for (k, &i) in ids.iter().enumerate() {
        let (js, ws) = top_influences(&m.weights[i]);
        let rest = m.shaped_vertex(i, &pose.betas);
        let want: Vec3 = (0..MAX_INFLUENCES)
            .map(|n| (kin.global[js[n] as usize] * rest + kin.offsets[js[n] as usize]) * ws[n] as f64)
            .sum();
        let got = &d["vertices"][k];
        worst = worst.max((Vec3::new(f(&got[0]), f(&got[1]), f(&got[2])) - want).norm());
    }
    assert!(worst < 1e-3, "the drawn mesh is {worst} m from the model's skinning of the drawn pose");
    eprintln!("drawn mesh: {} vertices within {:.2} mm of the model's skinning", ids.len(), worst * 1e3);
}

#[test]
fn the_viewer_shows_the_body_in_a_browser() {
    let Some(chrome) = chromium() else {
        assert!(
            std::env::var("EMPOSE_REQUIRE_BROWSER").as_deref() != Ok("1"),
            "EMPOSE_REQUIRE_BROWSER=1 but no Chromium found (install the Debian package `chromium`)"
        );
        eprintln!(
            "SKIPPED the_viewer_shows_the_body_in_a_browser: no Chromium (install `chromium` or set EMPOSE_CHROMIUM)"
        );
        return;
    };
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let listen = format!("udp://127.0.0.1:{port}");
    let mut server = Command::new(env!("CARGO_BIN_EXE_empose"))
        .args(["stream", "--listen", &listen, "--view", "127.0.0.1:0", "--demo-subject", "--seconds", "120"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(server.stderr.take().unwrap()).lines();
    let mut kill = Kill(vec![server]);
    let view = loop {
        let line = lines.next().expect("the server's announcement").unwrap();
        if let Some(url) = line.strip_prefix("viewer on ") {
            break url.trim().trim_start_matches("http://").trim_end_matches('/').to_string();
        }
    };
    // Keep the server's stderr drained.
    std::thread::spawn(move || lines.for_each(drop));
    let replay = Command::new(env!("CARGO_BIN_EXE_empose"))
        .args(["replay", "--demo", "--to", &listen, "--repeat", "10"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    kill.0.push(replay);

    let profile = tempfile::tempdir().unwrap();
    let browser = Command::new(&chrome)
        .args([
            "--headless=new",
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--window-size=960,720",
            "--remote-debugging-port=0",
            "--no-first-run",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(format!("http://{view}/"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    kill.0.push(browser);
    let started = Instant::now();
    let active = profile.path().join("DevToolsActivePort");
    let devtools = loop {
        if let Some(port) = std::fs::read_to_string(&active).ok().and_then(|t| t.lines().next().map(str::to_string)) {
            break format!("127.0.0.1:{port}");
        }
        assert!(started.elapsed() < Duration::from_secs(60), "Chromium did not open its DevTools port");
        std::thread::sleep(Duration::from_millis(100));
    };
    let page_ws = loop {
        let list: Value =
            http_get(&devtools, "/json/list").ok().and_then(|b| serde_json::from_str(&b).ok()).unwrap_or_default();
        let page = list.as_array().and_then(|ts| ts.iter().find(|t| t["type"] == "page").cloned());
        if let Some(url) = page.and_then(|p| p["webSocketDebuggerUrl"].as_str().map(str::to_string)) {
            break url;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "no page target");
        std::thread::sleep(Duration::from_millis(100));
    };
    let (ws, _) = tungstenite::connect(page_ws).unwrap();
    // A page that stops answering fails the test instead of hanging it.
    if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_ref() {
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    }
    let mut cdp = Cdp { ws, next: 0 };
    let probe = "JSON.stringify(window.empose ? {connected: empose.connected, hello: !!empose.hello, \
                 body: empose.bodyLoaded, poses: empose.poses, applied: empose.applied, dropped: empose.dropped, \
                 skeleton: empose.skeletonError, angle: empose.boneAngleError, loads: empose.bodyLoads, errors: empose.errors} : null)";
    let state = loop {
        let s: Value = cdp.eval(probe).as_str().and_then(|t| serde_json::from_str(t).ok()).unwrap_or_default();
        // Two seconds of poses, and the body reloaded in the estimated shape.
        if s["applied"].as_u64().unwrap_or(0) >= 120 && s["loads"].as_u64().unwrap_or(0) >= 2 {
            break s;
        }
        assert!(started.elapsed() < Duration::from_secs(90), "the page did not pose the body: {s}");
        std::thread::sleep(Duration::from_millis(250));
    };
    assert_eq!(state["connected"], true, "{state}");
    assert_eq!(state["hello"], true, "{state}");
    assert_eq!(state["body"], true, "{state}");
    assert_eq!(state["errors"], json!([]), "{state}");
    // The drawn skeleton on the server's joints: the page's rotations, root and hierarchy are
    // right. Not exactly: the mesh is drawn in a running mean of the estimated shape, the
    // server's joints are in each pose's (a wrong rotation convention is off by decimetres).
    let off = state["skeleton"].as_f64().expect("a skeleton check");
    let angle = state["angle"].as_f64().expect("a bone direction check");
    assert!(off < 0.03 && angle < 3.0, "the page's bones are {off} m and {angle} deg from the server's joints");

    // Pause: poses still arrive and are counted, none is drawn; Resume draws again.
    let counts = |cdp: &mut Cdp| {
        let v = cdp.eval("JSON.stringify([empose.poses, empose.applied])");
        let v: Vec<u64> = serde_json::from_str(v.as_str().unwrap()).unwrap();
        (v[0], v[1])
    };
    cdp.eval("document.getElementById('pause').click()");
    let (p0, a0) = counts(&mut cdp);
    std::thread::sleep(Duration::from_millis(600));
    let (p1, a1) = counts(&mut cdp);
    assert!(p1 > p0 + 10 && a1 == a0, "paused: poses {p0} -> {p1}, drawn {a0} -> {a1}");
    assert_eq!(cdp.eval("document.getElementById('pause').textContent"), "Resume");
    drawn_mesh_is_the_models(&mut cdp);
    cdp.eval("document.getElementById('pause').click()");
    std::thread::sleep(Duration::from_millis(300));
    assert!(counts(&mut cdp).1 > a1 + 5, "resumed, but nothing drawn");

    let shot = cdp.call("Page.captureScreenshot", json!({"format": "png"}));
    let png = base64::engine::general_purpose::STANDARD.decode(shot["data"].as_str().unwrap()).unwrap();
    let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("viewer-screenshot.png");
    std::fs::write(&out, &png).unwrap();
    let img = image::load_from_memory(&png).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    // Skin: warm and light (the background, floor and grid are blue-grey or grey, the sensors orange).
    let skin: Vec<(u32, u32)> = img
        .enumerate_pixels()
        .filter(|(_, _, p)| {
            let [r, g, b] = p.0.map(i32::from);
            r > 120 && r >= g && g >= b && b > 70 && (15..90).contains(&(r - b))
        })
        .map(|(x, y, _)| (x, y))
        .collect();
    let share = skin.len() as f64 / (w * h) as f64;
    assert!(share > 0.01, "{:.2}% skin pixels in {}: no body drawn", 100.0 * share, out.display());
    let (x0, x1) = (skin.iter().map(|p| p.0).min().unwrap(), skin.iter().map(|p| p.0).max().unwrap());
    let (y0, y1) = (skin.iter().map(|p| p.1).min().unwrap(), skin.iter().map(|p| p.1).max().unwrap());
    assert!(y1 - y0 > h / 4, "the body spans {} of {h} rows ({})", y1 - y0, out.display());
    assert!(y1 - y0 > x1 - x0, "a standing body is taller than wide: {}x{} ({})", x1 - x0, y1 - y0, out.display());
    eprintln!("viewer: {state}; screenshot {} ({:.1}% body pixels)", out.display(), 100.0 * share);
}
