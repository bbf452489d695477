//! Frames laid out as a contact sheet (PNG) or an animation (GIF).

use std::path::Path;

use empose_body::Vec3;
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbImage, RgbaImage};

use crate::raster::{Camera, Canvas, View, SENSOR};

/// One posed body: mesh vertices, a colour per face, sensor positions.
pub struct Body {
    /// Posed vertices (metres).
    pub vertices: Vec<Vec3>,
    /// Colour of each face.
    pub face_colours: Vec<[f32; 3]>,
    /// Sensor positions to mark.
    pub sensors: Vec<Vec3>,
}

/// One frame: bodies drawn side by side (e.g. truth, then estimate).
pub struct Cell {
    /// The bodies.
    pub bodies: Vec<Body>,
}

/// How cells are drawn.
pub struct Layout {
    /// Views, one row each.
    pub views: Vec<View>,
    /// Size of one body's panel, pixels.
    pub width: u32,
    pub height: u32,
    /// World up (unit).
    pub up: Vec3,
    /// The body's forward direction the front view looks against.
    pub forward: Vec3,
    /// Metres of height a panel shows.
    pub span: f64,
    /// Height of the floor along `up` (the lowest point over the frames).
    pub floor: f64,
    /// Cells per row of a contact sheet.
    pub columns: usize,
}

/// An error writing a picture.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct RenderError {
    path: String,
    message: String,
}

impl Layout {
    fn panel(&self, body: &Body, faces: &[[u32; 3]], view: View) -> RgbImage {
        let n = body.vertices.len().max(1) as f64;
        let mean = body.vertices.iter().fold(Vec3::zeros(), |a, v| a + v) / n;
        let ground = mean - self.up * self.up.dot(&mean) + self.up * self.floor;
        // The floor sits 4% above the panel's bottom edge, unless the body is
        // higher than the panel above it (climbing, jumping): then the view follows
        // the body up so that its top is 4% below the panel's top edge.
        let top = body.vertices.iter().map(|v| self.up.dot(v)).fold(f64::NEG_INFINITY, f64::max);
        let lift = (top - (self.floor + self.span * 0.92)).max(0.0);
        let centre = ground + self.up * (self.span * 0.46 + lift);
        let cam = Camera::new(view, self.up, self.forward, centre, self.span, self.width, self.height);
        let mut canvas = Canvas::new(self.width, self.height);
        canvas.ground(&cam, &ground);
        canvas.mesh(&cam, &body.vertices, faces, |f| body.face_colours[f]);
        let r = (self.height as i64 / 120).max(2);
        for s in &body.sensors {
            canvas.marker(&cam, s, r, SENSOR);
        }
        canvas.image
    }

    /// One cell: a row per view, the cell's bodies side by side in each.
    pub fn cell(&self, cell: &Cell, faces: &[[u32; 3]]) -> RgbImage {
        let nb = cell.bodies.len().max(1) as u32;
        let mut out =
            RgbImage::from_pixel(self.width * nb, self.height * self.views.len() as u32, image::Rgb([255; 3]));
        for (r, view) in self.views.iter().enumerate() {
            for (b, body) in cell.bodies.iter().enumerate() {
                let p = self.panel(body, faces, *view);
                image::imageops::overlay(&mut out, &p, (b as u32 * self.width) as i64, (r as u32 * self.height) as i64);
            }
        }
        out
    }

    /// Cells left to right, `columns` per row, with a thin gap between cells.
    pub fn sheet(&self, cells: &[RgbImage]) -> RgbImage {
        let Some(first) = cells.first() else { return RgbImage::new(1, 1) };
        let (cw, ch) = (first.width() + 4, first.height() + 4);
        let cols = self.columns.clamp(1, cells.len()) as u32;
        let rows = (cells.len() as u32).div_ceil(cols);
        let mut out = RgbImage::from_pixel(cw * cols, ch * rows, image::Rgb([230; 3]));
        for (i, c) in cells.iter().enumerate() {
            let (x, y) = ((i as u32 % cols) * cw + 2, (i as u32 / cols) * ch + 2);
            image::imageops::overlay(&mut out, c, x as i64, y as i64);
        }
        out
    }
}

fn error(path: &Path, e: impl std::fmt::Display) -> RenderError {
    RenderError { path: path.display().to_string(), message: e.to_string() }
}

/// Writes a PNG atomically.
pub fn write_png(image: &RgbImage, path: &Path) -> Result<(), RenderError> {
    empose_io::write_atomic_file(path, |file| {
        let mut w = std::io::BufWriter::new(file);
        image.write_to(&mut w, image::ImageFormat::Png).map_err(std::io::Error::other)?;
        std::io::Write::flush(&mut w)
    })
    .map_err(|e| error(path, e))
}

/// Writes an endlessly looping GIF with `delay_ms` per frame, atomically.
pub fn write_gif(frames: &[RgbImage], delay_ms: u32, path: &Path) -> Result<(), RenderError> {
    empose_io::write_atomic(path, |w| {
        let mut enc = GifEncoder::new_with_speed(w, 10);
        enc.set_repeat(Repeat::Infinite).map_err(std::io::Error::other)?;
        for f in frames {
            let rgba: RgbaImage = image::DynamicImage::ImageRgb8(f.clone()).into_rgba8();
            enc.encode_frame(Frame::from_parts(rgba, 0, 0, Delay::from_numer_denom_ms(delay_ms, 1)))
                .map_err(std::io::Error::other)?;
        }
        Ok(())
    })
    .map_err(|e| error(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows of `img` holding red (the body's colour here).
    fn red_rows(img: &RgbImage) -> Vec<u32> {
        (0..img.height())
            .filter(|&y| (0..img.width()).any(|x| img.get_pixel(x, y)[0] > 200 && img.get_pixel(x, y)[1] < 80))
            .collect()
    }

    #[test]
    fn a_body_above_the_panel_is_followed_up_and_one_on_the_floor_stands_on_it() {
        let layout = Layout {
            views: vec![View::Front],
            width: 80,
            height: 120,
            up: Vec3::y(),
            forward: Vec3::z(),
            span: 2.0,
            floor: 0.0,
            columns: 1,
        };
        // A flat upright triangle 0.8 m tall, standing on the floor, then lifted 2.5 m.
        let body = |lift: f64| Body {
            vertices: vec![Vec3::new(-0.3, lift, 0.0), Vec3::new(0.3, lift, 0.0), Vec3::new(0.0, lift + 0.8, 0.0)],
            face_colours: vec![[1.0, 0.0, 0.0]],
            sensors: Vec::new(),
        };
        let standing = red_rows(&layout.panel(&body(0.0), &[[0, 1, 2]], View::Front));
        // Its base on the floor, 4% above the bottom edge.
        assert!((standing.last().copied().unwrap() as i64 - 115).abs() <= 1, "{standing:?}");
        let climbing = red_rows(&layout.panel(&body(2.5), &[[0, 1, 2]], View::Front));
        assert!(!climbing.is_empty(), "the lifted body left the panel");
        // Its top 4% below the panel's top edge, all of it in view.
        assert!((climbing[0] as i64 - 5).abs() <= 1, "{climbing:?}");
        assert!(climbing.len() > 40, "{} rows", climbing.len());
    }
}
