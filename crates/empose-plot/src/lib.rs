//! Charts of results, so that the figures of docs/results.md come from one
//! script and read the same on every machine: a metric against a swept quantity
//! (one line per method: MPJPE against dropped samples, metal distortion or
//! calibration error) and bars per category (Fig. 6's per-sensor EM accuracy,
//! one panel per quantity, since millimetres and degrees share no axis). A chart
//! is a small JSON document ([`Chart`]) so that any script can write one.
//! Drawing is plotters' bitmap backend with DejaVu Sans compiled in (no system
//! fonts needed); PNG encoding is the `image` crate's, written through a
//! temporary file.
#![forbid(unsafe_code)]

use std::path::Path;

use plotters::prelude::*;
use serde::Deserialize;

/// A chart, as `empose plot` reads it from JSON.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Chart {
    /// One line with markers per series over a shared x axis.
    Lines {
        /// Caption above the plot.
        title: String,
        /// x-axis description (quantity and unit).
        x_label: String,
        /// y-axis description.
        y_label: String,
        /// The lines; a `null` y is a point not measured (left out).
        series: Vec<Line>,
    },
    /// One panel per series, one bar per category in each.
    Bars {
        /// Caption above the panels.
        title: String,
        /// Category names along x (e.g. sensors).
        categories: Vec<String>,
        /// The quantities, one panel each.
        series: Vec<BarSeries>,
    },
}

/// One line of a [`Chart::Lines`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Line {
    /// Legend entry.
    pub name: String,
    /// x values.
    pub x: Vec<f64>,
    /// y values, `None` where not measured.
    pub y: Vec<Option<f64>>,
}

/// One panel of a [`Chart::Bars`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BarSeries {
    /// Panel caption and y-axis description.
    pub name: String,
    /// One value per category, `None` where not measured.
    pub y: Vec<Option<f64>>,
}

/// What went wrong reading or drawing a chart.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The chart document is not what [`Chart`] describes.
    #[error("{origin}: {message}")]
    Spec { origin: String, message: String },
    /// Drawing or writing the PNG failed.
    #[error("{path}: {message}")]
    Output { path: String, message: String },
}

/// Line colours, distinguishable in colour and in greyscale print.
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 23, 23),
];

impl Chart {
    /// Parses chart JSON; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, PlotError> {
        let err = |message: String| PlotError::Spec { origin: origin.to_string(), message };
        let chart: Self = serde_json::from_str(text).map_err(|e| err(e.to_string()))?;
        chart.check().map_err(err)?;
        Ok(chart)
    }

    /// Every series as long as its axis, every value finite, something to draw.
    fn check(&self) -> Result<(), String> {
        let finite =
            |name: &str, field: &str, v: &[Option<f64>]| match v.iter().position(|y| y.is_some_and(|y| !y.is_finite()))
            {
                Some(i) => Err(format!("series '{name}': {field}[{i}] is not a finite number")),
                None => Ok(()),
            };
        match self {
            Self::Lines { series, .. } => {
                if series.is_empty() {
                    return Err("no series to draw".into());
                }
                for s in series {
                    if s.x.len() != s.y.len() || s.x.is_empty() {
                        return Err(format!(
                            "series '{}': {} x values and {} y values (expected as many, 1+)",
                            s.name,
                            s.x.len(),
                            s.y.len()
                        ));
                    }
                    finite(&s.name, "x", &s.x.iter().map(|&x| Some(x)).collect::<Vec<_>>())?;
                    finite(&s.name, "y", &s.y)?;
                }
                if series.iter().all(|s| s.y.iter().all(Option::is_none)) {
                    return Err("every y is null: nothing was measured".into());
                }
            }
            Self::Bars { categories, series, .. } => {
                if series.is_empty() || categories.is_empty() {
                    return Err("no categories or no series to draw".into());
                }
                for s in series {
                    if s.y.len() != categories.len() {
                        return Err(format!(
                            "series '{}': {} values for {} categories",
                            s.name,
                            s.y.len(),
                            categories.len()
                        ));
                    }
                    finite(&s.name, "y", &s.y)?;
                }
            }
        }
        Ok(())
    }

    /// Draws the chart as a `width` x `height` PNG at `path` (through a temporary file).
    pub fn write_png(&self, path: &Path, width: u32, height: u32) -> Result<(), PlotError> {
        let out = |message: String| PlotError::Output { path: path.display().to_string(), message };
        if !(200..=8000).contains(&width) || !(150..=8000).contains(&height) {
            return Err(out(format!("size {width}x{height}: expected 200-8000 x 150-8000 pixels")));
        }
        let pixels = self.draw(width, height).map_err(out)?;
        let image = image::RgbImage::from_raw(width, height, pixels).ok_or_else(|| out("pixel buffer size".into()))?;
        empose_io::write_atomic(path, |w| {
            let mut bytes = std::io::Cursor::new(Vec::new());
            image.write_to(&mut bytes, image::ImageFormat::Png).map_err(std::io::Error::other)?;
            w.write_all(bytes.get_ref())
        })
        .map_err(|e| out(e.to_string()))
    }

    /// The chart as RGB pixels, row-major.
    pub fn draw(&self, width: u32, height: u32) -> Result<Vec<u8>, String> {
        register_font();
        let mut pixels = vec![255u8; (width * height * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (width, height)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            match self {
                Self::Lines { title, x_label, y_label, series } => lines(&root, title, x_label, y_label, series),
                Self::Bars { title, categories, series } => bars(&root, title, categories, series),
            }
            .map_err(|e| e.to_string())?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(pixels)
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// plotters draws text with fonts registered by family name; DejaVu Sans is the one.
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font, compiled in; registering cannot fail but on a broken build.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

/// A padded axis range over `values` (including 0 for y when `from_zero`).
fn range(values: impl Iterator<Item = f64>, from_zero: bool) -> std::ops::Range<f64> {
    let (mut lo, mut hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if from_zero {
        lo = lo.min(0.0);
    }
    // One value (or none): a unit either side of it.
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        let mid = if lo.is_finite() { lo } else { 0.0 };
        (lo, hi) = (mid - 1.0, mid + 1.0);
    }
    let pad = (hi - lo) * 0.05;
    (if from_zero && lo >= 0.0 { lo } else { lo - pad })..hi + pad
}

fn lines(root: &Area, title: &str, x_label: &str, y_label: &str, series: &[Line]) -> DrawResult {
    let xs = range(series.iter().flat_map(|s| s.x.iter().copied()), false);
    let ys = range(series.iter().flat_map(|s| s.y.iter().flatten().copied()), true);
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 20))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(xs, ys)?;
    chart.configure_mesh().x_desc(x_label).y_desc(y_label).label_style(("sans-serif", 14)).draw()?;
    for (i, s) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let points: Vec<(f64, f64)> = s.x.iter().zip(&s.y).filter_map(|(&x, y)| y.map(|y| (x, y))).collect();
        chart
            .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))?
            .label(s.name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], colour.stroke_width(2)));
        chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

fn bars(root: &Area, title: &str, categories: &[String], series: &[BarSeries]) -> DrawResult {
    let root = root.titled(title, ("sans-serif", 20))?;
    let panels = root.split_evenly((series.len(), 1));
    for (k, (panel, s)) in panels.iter().zip(series).enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        let ys = range(s.y.iter().flatten().copied(), true);
        let n = categories.len();
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(34)
            .y_label_area_size(64)
            // A segmented 0..m has m + 1 segments.
            .build_cartesian_2d((0..n - 1).into_segmented(), ys)?;
        let names = categories.to_vec();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .light_line_style(WHITE)
            .y_desc(s.name.as_str())
            .x_labels(n)
            .x_label_formatter(&move |v| match v {
                SegmentValue::CenterOf(i) => names.get(*i).cloned().unwrap_or_default(),
                _ => String::new(),
            })
            .label_style(("sans-serif", 13))
            .draw()?;
        chart.draw_series(s.y.iter().enumerate().filter_map(|(i, y)| y.map(|y| (i, y))).map(|(i, y)| {
            let mut bar =
                Rectangle::new([(SegmentValue::Exact(i), 0.0), (SegmentValue::Exact(i + 1), y)], colour.filled());
            bar.set_margin(0, 0, 6, 6);
            bar
        }))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const LINES: &str = r#"{"kind": "lines", "title": "MPJPE against dropped samples", "x_label": "dropped %",
        "y_label": "MPJPE mm", "series": [{"name": "a", "x": [0, 10, 20], "y": [20, 25, null]},
        {"name": "b", "x": [0, 10, 20], "y": [30, 32, 40]}]}"#;

    /// Pixels of exactly this colour.
    fn count(pixels: &[u8], c: RGBColor) -> usize {
        pixels.chunks(3).filter(|p| p == &[c.0, c.1, c.2]).count()
    }

    #[test]
    fn a_line_chart_draws_every_series_in_its_colour_and_text() {
        let chart = Chart::parse(LINES, "c.json").unwrap();
        let pixels = chart.draw(640, 400).unwrap();
        assert!(count(&pixels, PALETTE[0]) > 100 && count(&pixels, PALETTE[1]) > 100);
        assert_eq!(count(&pixels, PALETTE[2]), 0, "a third colour with two series");
        // The caption, labels and ticks are drawn: dark anti-aliased glyph pixels.
        let dark = pixels.chunks(3).filter(|p| p.iter().all(|&v| v < 90)).count();
        assert!(dark > 500, "{dark} dark pixels: is the text drawn?");
    }

    #[test]
    fn a_bar_chart_has_a_panel_per_series_and_writes_a_png() {
        let text = r#"{"kind": "bars", "title": "EM accuracy per sensor", "categories": ["head", "back", "left_hand"],
            "series": [{"name": "median position error mm", "y": [2.0, 1.0, 9.5]},
            {"name": "median angle error deg", "y": [0.5, 0.3, null]}]}"#;
        let chart = Chart::parse(text, "b.json").unwrap();
        let pixels = chart.draw(600, 500).unwrap();
        let (a, b) = (count(&pixels, PALETTE[0]), count(&pixels, PALETTE[1]));
        assert!(a > 2000 && b > 200, "{a} / {b} bar pixels");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bars.png");
        chart.write_png(&path, 600, 500).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!((img.width(), img.height()), (600, 500));
        assert_eq!(img.into_raw(), pixels);
    }

    #[test]
    fn bad_charts_are_refused_by_field() {
        for (text, expected) in [
            (LINES.replace("[20, 25, null]", "[20, 25]"), "series 'a': 3 x values and 2 y values"),
            (
                LINES.replace("\"x\": [0, 10, 20], \"y\": [30", "\"x\": [0, 1e999, 20], \"y\": [30"),
                "number out of range at line 3",
            ),
            (LINES.replace("\"kind\": \"lines\"", "\"kind\": \"pie\""), "unknown variant `pie`"),
            (
                LINES.replace("[20, 25, null]", "[null, null, null]").replace("[30, 32, 40]", "[null, null, null]"),
                "nothing was measured",
            ),
            (
                r#"{"kind": "bars", "title": "t", "categories": ["a"], "series": [{"name": "s", "y": [1, 2]}]}"#
                    .to_string(),
                "2 values for 1 categories",
            ),
        ] {
            let err = Chart::parse(&text, "c.json").unwrap_err().to_string();
            assert!(err.starts_with("c.json: ") && err.contains(expected), "{expected}: {err}");
        }
        let chart = Chart::parse(LINES, "c.json").unwrap();
        let err = chart.write_png(Path::new("/nonexistent-dir/x.png"), 640, 400).unwrap_err().to_string();
        assert!(err.contains("/nonexistent-dir/x.png"), "{err}");
        let err = chart.write_png(Path::new("x.png"), 10, 400).unwrap_err().to_string();
        assert!(err.contains("size 10x400"), "{err}");
    }
}
