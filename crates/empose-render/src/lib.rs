//! Pictures of bodies, so that anyone can see what a clip or an estimate does:
//! posed meshes drawn flat-shaded from the front and the side by a small
//! z-buffered triangle rasteriser, sensors as markers, several frames laid out
//! as a PNG contact sheet or played as an animated GIF. An estimate can be drawn
//! next to its truth, grey for the truth and coloured by per-joint error for the
//! estimate. It sits at the right end of the data flow beside the CLI and takes
//! meshes as plain vertices and faces.
//!
//! Why a rasteriser of its own: the maintained 2D renderers (tiny-skia, raqote)
//! fill paths without a depth buffer, and a body's arms in front of its trunk
//! need one; a flat-shaded z-buffer fill is a few dozen lines. PNG and GIF
//! encoding come from the `image` crate.
#![forbid(unsafe_code)]

mod raster;
mod sheet;

pub use raster::{error_colour, Camera, Canvas, View, GREY, SENSOR};
pub use sheet::{write_gif, write_png, Body, Cell, Layout, RenderError};
