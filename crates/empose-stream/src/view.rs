//! `empose stream --view`: an HTTP server for the browser viewer. Its page,
//! script and three.js (vendored, MIT, `viewer/three/LICENSE`) are embedded in
//! the binary; `/body.glb?betas=B1,B2,...` is the body model's glTF export at
//! that shape (the page asks for the estimated one), `/config.json` says where
//! the poses' WebSocket is.

use std::convert::Infallible;
use std::sync::Arc;

use empose_body::BodyModel;
use http_body_util::Full;
use hyper::body::{Bytes, Incoming};
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::TokioIo;
use tokio::net::TcpListener;

macro_rules! viewer_file {
    ($path:literal, $mime:literal) => {
        (concat!("/", $path), $mime, include_bytes!(concat!("../viewer/", $path)) as &[u8])
    };
}

/// The embedded files: URL path, media type, contents.
pub const FILES: &[(&str, &str, &[u8])] = &[
    viewer_file!("index.html", "text/html; charset=utf-8"),
    viewer_file!("viewer.js", "text/javascript; charset=utf-8"),
    viewer_file!("three/build/three.module.js", "text/javascript; charset=utf-8"),
    viewer_file!("three/build/three.core.js", "text/javascript; charset=utf-8"),
    viewer_file!("three/addons/loaders/GLTFLoader.js", "text/javascript; charset=utf-8"),
    viewer_file!("three/addons/controls/OrbitControls.js", "text/javascript; charset=utf-8"),
    viewer_file!("three/addons/utils/BufferGeometryUtils.js", "text/javascript; charset=utf-8"),
    viewer_file!("three/addons/utils/SkeletonUtils.js", "text/javascript; charset=utf-8"),
    viewer_file!("three/LICENSE", "text/plain; charset=utf-8"),
    viewer_file!("three/VENDORED.md", "text/plain; charset=utf-8"),
];

/// What the viewer serves beside its embedded files.
#[derive(Debug, Clone)]
pub struct Site {
    /// The body model whose skinned glTF export the page draws.
    pub model: Arc<BodyModel>,
    /// Its shape when a request names none.
    pub betas: Vec<f64>,
    /// The WebSocket's port (the page connects to the host it was loaded from).
    pub ws_port: u16,
}

/// Shape coefficients from a query `betas=B1,B2,...` (missing ones 0, extra ones an error).
fn query_betas(site: &Site, query: Option<&str>) -> Result<Vec<f64>, String> {
    let Some(list) = query.unwrap_or("").split('&').find_map(|kv| kv.strip_prefix("betas=")) else {
        return Ok(site.betas.clone());
    };
    let mut betas = vec![0.0; site.model.shape_dims];
    for (i, v) in list.split(',').filter(|v| !v.is_empty()).enumerate() {
        let x: f64 = v.parse().map_err(|_| format!("betas: '{v}' is not a number"))?;
        if !(x.is_finite() && x.abs() <= 10.0) {
            return Err(format!("betas: {v} is outside [-10, 10]"));
        }
        *betas.get_mut(i).ok_or_else(|| format!("betas: more than the model's {}", site.model.shape_dims))? = x;
    }
    Ok(betas)
}

fn respond(status: StatusCode, mime: &str, body: Bytes) -> Response<Full<Bytes>> {
    Response::builder()
        .status(status)
        .header("content-type", mime)
        .header("cache-control", "no-store")
        .body(Full::new(body))
        .unwrap_or_default()
}

/// The response to one request: GET or HEAD of a known path, else 400, 404 or 405.
pub fn route(site: &Site, method: &Method, path: &str, query: Option<&str>) -> Response<Full<Bytes>> {
    if method != Method::GET && method != Method::HEAD {
        return respond(StatusCode::METHOD_NOT_ALLOWED, "text/plain", Bytes::from_static(b"GET only\n"));
    }
    let path = if path == "/" { "/index.html" } else { path };
    let (mime, body) = match path {
        "/body.glb" => match query_betas(site, query) {
            Ok(betas) => {
                ("model/gltf-binary", Bytes::from(empose_body::gltf::skinned_glb(&site.model, &betas, None, None)))
            }
            Err(e) => return respond(StatusCode::BAD_REQUEST, "text/plain", Bytes::from(format!("{e}\n"))),
        },
        "/config.json" => ("application/json", Bytes::from(format!("{{\"ws_port\":{}}}", site.ws_port))),
        _ => match FILES.iter().find(|(p, _, _)| *p == path) {
            Some((_, mime, bytes)) => (*mime, Bytes::from_static(bytes)),
            None => return respond(StatusCode::NOT_FOUND, "text/plain", Bytes::from(format!("no {path}\n"))),
        },
    };
    let body = if method == Method::HEAD { Bytes::new() } else { body };
    respond(StatusCode::OK, mime, body)
}

/// Serves the viewer on `listener` until the task is dropped.
pub async fn serve_view(listener: TcpListener, site: Site) {
    let site = Arc::new(site);
    while let Ok((conn, _)) = listener.accept().await {
        let site = site.clone();
        tokio::spawn(async move {
            let service = hyper::service::service_fn(move |req: Request<Incoming>| {
                let r = route(&site, req.method(), req.uri().path(), req.uri().query());
                async move { Ok::<_, Infallible>(r) }
            });
            // A client that goes away mid-request is its own business.
            let _ = hyper::server::conn::http1::Builder::new().serve_connection(TokioIo::new(conn), service).await;
        });
    }
}
