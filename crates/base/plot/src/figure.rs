//! Figures of several layers per panel: curves to compare (densities of a reference and its
//! execution), point clouds (a shared PCA) and line segments (a robot's links, for pictures of
//! poses), with a legend and, for poses, equal scales on both axes.

use std::path::Path;

use plotters::prelude::*;

use crate::{PlotError, bounds, font, tick, write_rgb_png};

/// How a layer's points are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mark {
    /// A polyline through the points in order.
    Line,
    /// A dot at each point.
    Dots,
    /// Points taken in pairs, a segment each (a link from parent to child).
    Segments,
}

/// One set of points in one colour.
#[derive(Debug, Clone)]
pub struct Layer {
    /// Shown in the legend; empty: not listed.
    pub label: String,
    pub color: (u8, u8, u8),
    pub mark: Mark,
    pub points: Vec<(f64, f64)>,
}

/// One panel of a figure.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    /// The same metres per pixel on both axes (pictures of poses).
    pub equal_aspect: bool,
    pub layers: Vec<Layer>,
}

/// Panels in a grid, each `panel_size` pixels.
#[derive(Debug, Clone)]
pub struct Figure {
    pub title: String,
    pub columns: usize,
    pub panel_size: (u32, u32),
    pub panels: Vec<Panel>,
}

/// Widens the narrower of two ranges so that both have `w / h` units per pixel ratio.
fn equalise(x: (f64, f64), y: (f64, f64), w: f64, h: f64) -> ((f64, f64), (f64, f64)) {
    let (xs, ys) = ((x.1 - x.0) / w, (y.1 - y.0) / h);
    let s = xs.max(ys);
    let grow = |r: (f64, f64), span: f64| {
        let c = 0.5 * (r.0 + r.1);
        (c - 0.5 * span, c + 0.5 * span)
    };
    (grow(x, s * w), grow(y, s * h))
}

impl Figure {
    /// Draws the figure to `path` (PNG, written atomically). Returns whether it has text.
    pub fn write_png(&self, path: &Path) -> Result<bool, PlotError> {
        let with_text = font();
        let shown = path.display().to_string();
        let draw = |e: String| PlotError::Draw {
            path: shown.clone(),
            reason: e,
        };
        let columns = self.columns.max(1);
        let rows = self.panels.len().div_ceil(columns).max(1);
        let (pw, ph) = self.panel_size;
        let (w, h) = (pw * columns as u32, ph * rows as u32 + 40);
        let mut pixels = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| draw(e.to_string()))?;
            let body = if with_text {
                root.titled(&self.title, ("sans-serif", 20))
                    .map_err(|e| draw(e.to_string()))?
            } else {
                root.margin(40, 0, 0, 0)
            };
            for (panel, area) in self.panels.iter().zip(body.split_evenly((rows, columns))) {
                let all = || {
                    panel
                        .layers
                        .iter()
                        .flat_map(|l| l.points.iter().copied())
                        .filter(|(x, y)| x.is_finite() && y.is_finite())
                };
                let (mut xr, mut yr) = (bounds(all().map(|p| p.0)), bounds(all().map(|p| p.1)));
                if panel.equal_aspect {
                    // The plotting area, less the label areas and margins below.
                    let (aw, ah) = (f64::from(pw) - 80.0, f64::from(ph) - 70.0);
                    (xr, yr) = equalise(xr, yr, aw.max(1.0), ah.max(1.0));
                }
                let mut builder = ChartBuilder::on(&area);
                builder.margin(8);
                if with_text {
                    builder
                        .caption(&panel.title, ("sans-serif", 14))
                        .x_label_area_size(28)
                        .y_label_area_size(48);
                }
                let mut chart = builder
                    .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
                    .map_err(|e| draw(e.to_string()))?;
                let mut mesh = chart.configure_mesh();
                mesh.x_labels(4)
                    .y_labels(4)
                    .x_label_formatter(&tick)
                    .y_label_formatter(&tick);
                if with_text {
                    mesh.x_desc(&panel.x_label).label_style(("sans-serif", 11));
                }
                mesh.draw().map_err(|e| draw(e.to_string()))?;
                let mut labelled = false;
                for layer in &panel.layers {
                    let color = RGBColor(layer.color.0, layer.color.1, layer.color.2);
                    let pts: Vec<(f64, f64)> = layer.points.clone();
                    let drawn = match layer.mark {
                        Mark::Line => chart.draw_series(LineSeries::new(
                            pts.into_iter()
                                .filter(|(x, y)| x.is_finite() && y.is_finite()),
                            color.stroke_width(2),
                        )),
                        Mark::Dots => chart.draw_series(
                            pts.into_iter()
                                .filter(|(x, y)| x.is_finite() && y.is_finite())
                                .map(|p| Circle::new(p, 2, color.filled())),
                        ),
                        Mark::Segments => chart
                            .draw_series(pts.chunks_exact(2).map(|s| {
                                PathElement::new(vec![s[0], s[1]], color.stroke_width(2))
                            })),
                    }
                    .map_err(|e| draw(e.to_string()))?;
                    if with_text && !layer.label.is_empty() {
                        drawn.label(layer.label.clone()).legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(3))
                        });
                        labelled = true;
                    }
                }
                if labelled {
                    chart
                        .configure_series_labels()
                        .background_style(WHITE.mix(0.8))
                        .border_style(BLACK)
                        .label_font(("sans-serif", 11))
                        .draw()
                        .map_err(|e| draw(e.to_string()))?;
                }
            }
            root.present().map_err(|e| draw(e.to_string()))?;
        }
        write_rgb_png(path, w, h, &pixels)?;
        Ok(with_text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_aspect_gives_both_axes_one_scale() {
        let (x, y) = equalise((0.0, 1.0), (0.0, 4.0), 200.0, 200.0);
        assert_eq!((x.1 - x.0, y.1 - y.0), (4.0, 4.0));
        assert_eq!(x, (-1.5, 2.5), "widened about its centre");
        let (x, y) = equalise((0.0, 2.0), (0.0, 1.0), 400.0, 100.0);
        assert!(((x.1 - x.0) / 400.0 - (y.1 - y.0) / 100.0).abs() < 1e-12);
    }

    #[test]
    fn a_figure_of_every_mark_is_a_png_of_its_grid() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.png");
        let layer = |mark, label: &str| Layer {
            label: label.into(),
            color: (200, 30, 30),
            mark,
            points: vec![(0.0, 0.0), (1.0, 1.0), (2.0, 0.5), (3.0, f64::NAN)],
        };
        let figure = Figure {
            title: "poses".into(),
            columns: 3,
            panel_size: (200, 180),
            panels: vec![
                Panel {
                    title: "line".into(),
                    layers: vec![layer(Mark::Line, "reference"), layer(Mark::Dots, "")],
                    ..Panel::default()
                },
                Panel {
                    title: "links".into(),
                    equal_aspect: true,
                    layers: vec![layer(Mark::Segments, "execution")],
                    ..Panel::default()
                },
                Panel::default(),
                Panel::default(),
            ],
        };
        figure.write_png(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((w, h), (600, 2 * 180 + 40));
    }
}
