//! PNG line charts: a grid of panels, one series each, over a shared x axis (learning curves
//! against environment steps); and [`Figure`]s of several layers a panel (curves to compare,
//! point clouds, line segments for pictures of poses); and [`Mosaic`]s of rendered pictures
//! with captions.
//!
//! Text needs a TrueType font; plotters is built without system font discovery (it would need
//! fontconfig at build time), so the first of [`FONT_CANDIDATES`] that exists is registered at run
//! time. Without one the charts are drawn without text and [`Chart::write_png`] says so.

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;

mod figure;
mod mosaic;
pub use figure::{Figure, Layer, Mark, Panel};
pub use mosaic::{Mosaic, Tile};

/// Where the DejaVu Sans font of Debian's fonts-dejavu-core (and most Linux systems) lives.
pub const FONT_CANDIDATES: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: {reason}")]
    Draw { path: String, reason: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// One panel: a title and its (x, y) points.
#[derive(Debug, Clone)]
pub struct Series {
    pub title: String,
    pub points: Vec<(f64, f64)>,
}

/// Panels laid out in a grid.
#[derive(Debug, Clone)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub series: Vec<Series>,
    pub columns: usize,
}

/// Whether a font was found and registered (once per process).
fn font() -> bool {
    static FONT: OnceLock<bool> = OnceLock::new();
    *FONT.get_or_init(|| {
        for path in FONT_CANDIDATES {
            if let Ok(bytes) = std::fs::read(path) {
                // plotters keeps registered fonts for the process's lifetime.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

impl Chart {
    /// Draws the chart to `path` (PNG, written atomically). Returns whether it has text.
    pub fn write_png(&self, path: &Path) -> Result<bool, PlotError> {
        let with_text = font();
        let shown = path.display().to_string();
        let draw = |e: String| PlotError::Draw {
            path: shown.clone(),
            reason: e,
        };
        let columns = self.columns.max(1);
        let rows = self.series.len().div_ceil(columns).max(1);
        let (w, h) = (420 * columns as u32, 300 * rows as u32 + 40);
        let mut pixels = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| draw(e.to_string()))?;
            let body = if with_text {
                root.titled(&self.title, ("sans-serif", 22))
                    .map_err(|e| draw(e.to_string()))?
            } else {
                root.margin(40, 0, 0, 0)
            };
            let panels = body.split_evenly((rows, columns));
            for (s, area) in self.series.iter().zip(panels.iter()) {
                let pts: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .copied()
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .collect();
                let (x0, x1) = bounds(pts.iter().map(|p| p.0));
                let (y0, y1) = bounds(pts.iter().map(|p| p.1));
                let mut builder = ChartBuilder::on(area);
                builder.margin(8);
                if with_text {
                    builder
                        .caption(&s.title, ("sans-serif", 16))
                        .x_label_area_size(28)
                        .y_label_area_size(56);
                }
                let mut chart = builder
                    .build_cartesian_2d(x0..x1, y0..y1)
                    .map_err(|e| draw(e.to_string()))?;
                let mut mesh = chart.configure_mesh();
                mesh.x_labels(4)
                    .y_labels(5)
                    .x_label_formatter(&tick)
                    .y_label_formatter(&tick);
                if with_text {
                    mesh.x_desc(&self.x_label).label_style(("sans-serif", 12));
                }
                mesh.draw().map_err(|e| draw(e.to_string()))?;
                chart
                    .draw_series(LineSeries::new(pts, &BLUE))
                    .map_err(|e| draw(e.to_string()))?;
            }
            root.present().map_err(|e| draw(e.to_string()))?;
        }
        write_rgb_png(path, w, h, &pixels)?;
        Ok(with_text)
    }
}

/// A tick label that stays readable from 1e-5 (learning rates) to millions (environment steps).
fn tick(v: &f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 1e6 {
        format!("{:.1}M", v / 1e6)
    } else if a >= 1e4 {
        format!("{:.0}k", v / 1e3)
    } else if a >= 0.01 {
        format!("{}", (v * 1e3).round() / 1e3)
    } else {
        format!("{v:.1e}")
    }
}

/// The range of `values`, padded, never empty.
fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    // A flat or nearly flat curve (a share that stays 1, a metric no round moves) still needs a
    // span wide enough that its ticks read as different numbers at tick()'s three decimals.
    let pad = ((hi - lo) * 0.05).max(lo.abs().max(hi.abs()) * 0.02);
    // All at zero (a panel's one point at round 0): a unit either side.
    let pad = if pad > 1e-9 { pad } else { 1.0 };
    (lo - pad, hi + pad)
}

/// RGB pixels as PNG bytes.
/// Encodes `rgb` (`w` x `h`, rows top to bottom) as a PNG at `path`, written atomically.
fn write_rgb_png(path: &Path, w: u32, h: u32, rgb: &[u8]) -> Result<(), PlotError> {
    let shown = path.display().to_string();
    let image = image_png(w, h, rgb).map_err(|reason| PlotError::Draw {
        path: shown.clone(),
        reason,
    })?;
    gentrack_atomic::write_bytes(path, &image).map_err(|source| PlotError::Io {
        path: shown,
        source,
    })
}

fn image_png(w: u32, h: u32, rgb: &[u8]) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, w, h);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
        writer.write_image_data(rgb).map_err(|e| e.to_string())?;
    }
    Ok(out)
}

#[cfg(test)]
mod tick_tests {
    #[test]
    fn ticks_read_at_every_scale() {
        assert_eq!(super::tick(&2_500_000.0), "2.5M");
        assert_eq!(super::tick(&150_000.0), "150k");
        assert_eq!(super::tick(&0.0123), "0.012");
        assert_eq!(super::tick(&1e-5), "1.0e-5");
        assert_eq!(super::tick(&0.0), "0");
    }

    #[test]
    fn a_flat_curve_gets_ticks_that_differ() {
        for v in [1.0, 0.34, 0.418, 100.0, -2.0, 0.0] {
            let (lo, hi) = super::bounds([v, v].into_iter());
            assert!(lo < v && v < hi, "{v}: {lo}..{hi}");
            let labels: Vec<String> = (0..=4)
                .map(|i| super::tick(&(lo + (hi - lo) * i as f64 / 4.0)))
                .collect();
            for pair in labels.windows(2) {
                assert_ne!(pair[0], pair[1], "{v}: {labels:?}");
            }
        }
        assert_eq!(super::bounds(std::iter::empty()), (0.0, 1.0));
        assert_eq!(super::bounds([0.0].into_iter()), (-1.0, 1.0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_is_a_png_of_the_requested_size() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let chart = Chart {
            title: "run".into(),
            x_label: "env steps".into(),
            columns: 2,
            series: vec![
                Series {
                    title: "return".into(),
                    points: (0..50).map(|i| (i as f64, (i as f64).sqrt())).collect(),
                },
                Series {
                    title: "empty".into(),
                    points: vec![],
                },
                Series {
                    title: "nan".into(),
                    points: vec![(0.0, f64::NAN), (1.0, 2.0)],
                },
            ],
        };
        chart.write_png(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        // IHDR: width and height, big-endian, after the 8-byte signature and 8-byte chunk header.
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((w, h), (840, 640));
    }
}
