//! Orthographic cameras, a z-buffer and flat-shaded triangles.

use empose_body::Vec3;
use image::{Rgb, RgbImage};

/// The truth's colour.
pub const GREY: [f32; 3] = [0.72, 0.72, 0.74];
/// Sensor markers.
pub const SENSOR: [f32; 3] = [0.85, 0.1, 0.1];

/// Which side of the body the camera looks from (in the body's heading frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// From in front of the body (it faces the camera, its left on the picture's right).
    Front,
    /// From the body's right side (it faces the picture's right).
    Side,
}

/// An orthographic camera: up is world up; `heading` is the body's forward
/// direction on the ground, which the front view looks against.
#[derive(Debug, Clone, Copy)]
pub struct Camera {
    /// Picture x axis in the world.
    right: Vec3,
    /// World up.
    up: Vec3,
    /// Towards the camera.
    toward: Vec3,
    /// Pixels per metre.
    scale: f64,
    /// World point at the picture's centre.
    centre: Vec3,
    width: u32,
    height: u32,
}

impl Camera {
    /// A camera for `view` of a body facing `forward` (any length, on the ground
    /// plane), with `up` the world up, showing `span` metres of height centred on `centre`.
    pub fn new(view: View, up: Vec3, forward: Vec3, centre: Vec3, span: f64, width: u32, height: u32) -> Self {
        let forward = (forward - up * up.dot(&forward)).try_normalize(1e-9).unwrap_or_else(|| up.cross(&Vec3::x()));
        let left = up.cross(&forward);
        let (right, toward) = match view {
            View::Front => (left, forward),
            View::Side => (forward, -left),
        };
        Self { right, up, toward, scale: height as f64 / span, centre, width, height }
    }

    /// Picture coordinates (x right, y down, pixels) and depth (larger = nearer).
    pub fn project(&self, p: &Vec3) -> (f64, f64, f64) {
        let d = p - self.centre;
        (
            self.width as f64 / 2.0 + self.scale * d.dot(&self.right),
            self.height as f64 / 2.0 - self.scale * d.dot(&self.up),
            d.dot(&self.toward),
        )
    }
}

/// A picture with its depth buffer.
pub struct Canvas {
    /// The picture.
    pub image: RgbImage,
    depth: Vec<f64>,
}

fn to_rgb(c: [f32; 3]) -> Rgb<u8> {
    Rgb(c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
}

impl Canvas {
    /// A white canvas.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            image: RgbImage::from_pixel(width, height, Rgb([255, 255, 255])),
            depth: vec![f64::NEG_INFINITY; (width * height) as usize],
        }
    }

    /// A horizontal line at world height `y0` (the ground), light grey, behind everything.
    pub fn ground(&mut self, cam: &Camera, point_on_ground: &Vec3) {
        let (_, y, _) = cam.project(point_on_ground);
        let y = y.round();
        if y >= 0.0 && (y as u32) < self.image.height() {
            for x in 0..self.image.width() {
                self.image.put_pixel(x, y as u32, Rgb([190, 190, 190]));
            }
        }
    }

    /// Flat-shaded triangles, each face in its colour.
    pub fn mesh(&mut self, cam: &Camera, vertices: &[Vec3], faces: &[[u32; 3]], colour: impl Fn(usize) -> [f32; 3]) {
        let projected: Vec<(f64, f64, f64)> = vertices.iter().map(|v| cam.project(v)).collect();
        for (fi, f) in faces.iter().enumerate() {
            let [a, b, c] = f.map(|i| i as usize);
            let n = (vertices[b] - vertices[a]).cross(&(vertices[c] - vertices[a]));
            let Some(n) = n.try_normalize(1e-18) else { continue };
            // Light from the camera: both sides of a face lit alike (the mesh may be open).
            let shade = 0.35 + 0.65 * n.dot(&cam.toward).abs();
            let base = colour(fi);
            let rgb = to_rgb(base.map(|v| v * shade as f32));
            self.triangle(projected[a], projected[b], projected[c], rgb);
        }
    }

    fn triangle(&mut self, p0: (f64, f64, f64), p1: (f64, f64, f64), p2: (f64, f64, f64), rgb: Rgb<u8>) {
        let (w, h) = (self.image.width() as i64, self.image.height() as i64);
        let area = (p1.0 - p0.0) * (p2.1 - p0.1) - (p1.1 - p0.1) * (p2.0 - p0.0);
        if area.abs() < 1e-12 {
            return;
        }
        let x0 = p0.0.min(p1.0).min(p2.0).floor().max(0.0) as i64;
        let x1 = (p0.0.max(p1.0).max(p2.0).ceil() as i64).min(w - 1);
        let y0 = p0.1.min(p1.1).min(p2.1).floor().max(0.0) as i64;
        let y1 = (p0.1.max(p1.1).max(p2.1).ceil() as i64).min(h - 1);
        let edge =
            |a: (f64, f64, f64), b: (f64, f64, f64), x: f64, y: f64| (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let w0 = edge(p1, p2, px, py) / area;
                let w1 = edge(p2, p0, px, py) / area;
                let w2 = edge(p0, p1, px, py) / area;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * p0.2 + w1 * p1.2 + w2 * p2.2;
                let k = (y * w + x) as usize;
                if z > self.depth[k] {
                    self.depth[k] = z;
                    self.image.put_pixel(x as u32, y as u32, rgb);
                }
            }
        }
    }

    /// A square marker of half-size `r` pixels at `p`, drawn over the surface it sits on.
    pub fn marker(&mut self, cam: &Camera, p: &Vec3, r: i64, colour: [f32; 3]) {
        let (x, y, z) = cam.project(p);
        let (w, h) = (self.image.width() as i64, self.image.height() as i64);
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        // A sensor on the far side of the body stays hidden; 3 cm of depth slack lets it sit on the skin.
        let slack = 0.03;
        for yy in (cy - r).max(0)..=(cy + r).min(h - 1) {
            for xx in (cx - r).max(0)..=(cx + r).min(w - 1) {
                let k = (yy * w + xx) as usize;
                if z + slack >= self.depth[k] {
                    self.image.put_pixel(xx as u32, yy as u32, to_rgb(colour));
                }
            }
        }
    }
}

/// Colour for a per-joint error: green at 0, yellow at `scale_mm` / 2, red at `scale_mm` and beyond.
pub fn error_colour(error_mm: f64, scale_mm: f64) -> [f32; 3] {
    let t = (error_mm / scale_mm).clamp(0.0, 1.0) as f32;
    if t < 0.5 {
        [0.2 + 1.5 * t, 0.75, 0.25 - 0.3 * t]
    } else {
        [0.95, 0.75 - 1.3 * (t - 0.5), 0.1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearer_triangle_wins_and_front_view_mirrors_left_to_the_right() {
        let up = Vec3::y();
        let cam = Camera::new(View::Front, up, Vec3::z(), Vec3::zeros(), 2.0, 100, 100);
        // The body's left (+X) lands on the picture's right.
        assert!(cam.project(&Vec3::new(0.5, 0.0, 0.0)).0 > 50.0);
        // Side view: the body's front (+Z) on the picture's right.
        let side = Camera::new(View::Side, up, Vec3::z(), Vec3::zeros(), 2.0, 100, 100);
        assert!(side.project(&Vec3::new(0.0, 0.0, 0.5)).0 > 50.0);
        let mut c = Canvas::new(100, 100);
        let quad = |z: f64| vec![Vec3::new(-0.5, -0.5, z), Vec3::new(0.5, -0.5, z), Vec3::new(0.0, 0.5, z)];
        let mut v = quad(0.0);
        v.extend(quad(0.2));
        let faces = [[0, 1, 2], [3, 4, 5]];
        // Draw the near one first: the far one must not overwrite it.
        c.mesh(&cam, &v, &[faces[1]], |_| [1.0, 0.0, 0.0]);
        c.mesh(&cam, &v, &[faces[0]], |_| [0.0, 0.0, 1.0]);
        let p = c.image.get_pixel(50, 60);
        assert!(p[0] > 100 && p[2] < 50, "{p:?}");
        assert_eq!(*c.image.get_pixel(2, 2), Rgb([255, 255, 255]));
    }

    #[test]
    fn error_colours_run_green_to_red() {
        let g = error_colour(0.0, 100.0);
        let r = error_colour(200.0, 100.0);
        assert!(g[1] > g[0] && r[0] > r[1]);
    }
}
