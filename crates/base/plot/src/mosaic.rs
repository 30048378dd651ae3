//! Pictures in a grid, a caption over each and a title and legend over all: rendered frames of
//! the robot with the words that say what they show.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::{PlotError, font, write_rgb_png};

/// One picture: RGB rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Tile {
    pub caption: String,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// Tiles in `columns` columns under a title, with a legend of colours at the title's right.
#[derive(Debug, Clone, PartialEq)]
pub struct Mosaic {
    pub title: String,
    pub columns: usize,
    pub tiles: Vec<Tile>,
    pub legend: Vec<(String, (u8, u8, u8))>,
}

/// Height of the title band and of each caption band, pixels.
const TITLE_H: u32 = 36;
const CAPTION_H: u32 = 20;

impl Mosaic {
    /// Size of the whole picture, pixels.
    pub fn size(&self) -> (u32, u32) {
        let columns = self.columns.max(1);
        let (cw, ch) = self.cell();
        let rows = self.tiles.len().div_ceil(columns).max(1);
        (cw * columns as u32, TITLE_H + ch * rows as u32)
    }

    fn cell(&self) -> (u32, u32) {
        let w = self.tiles.iter().map(|t| t.width).max().unwrap_or(1);
        let h = self.tiles.iter().map(|t| t.height).max().unwrap_or(1);
        (w, h + CAPTION_H)
    }

    /// Draws the mosaic to `path` (PNG, written atomically). Returns whether it has text.
    pub fn write_png(&self, path: &Path) -> Result<bool, PlotError> {
        let shown = path.display().to_string();
        let draw = |e: String| PlotError::Draw {
            path: shown.clone(),
            reason: e,
        };
        if let Some(t) = self
            .tiles
            .iter()
            .find(|t| t.rgb.len() != 3 * (t.width * t.height) as usize)
        {
            return Err(draw(format!(
                "tile `{}` has {} bytes for {}x{} RGB",
                t.caption,
                t.rgb.len(),
                t.width,
                t.height
            )));
        }
        let with_text = font();
        let (w, h) = self.size();
        let (cw, ch) = self.cell();
        let columns = self.columns.max(1);
        let mut pixels = vec![255u8; (w * h * 3) as usize];
        let origin = |k: usize| {
            let (c, r) = ((k % columns) as u32, (k / columns) as u32);
            (c * cw, TITLE_H + r * ch)
        };
        for (k, t) in self.tiles.iter().enumerate() {
            let (x0, y0) = origin(k);
            for row in 0..t.height {
                let src = 3 * (row * t.width) as usize;
                let dst = 3 * ((y0 + CAPTION_H + row) * w + x0) as usize;
                pixels[dst..dst + 3 * t.width as usize]
                    .copy_from_slice(&t.rgb[src..src + 3 * t.width as usize]);
            }
        }
        if with_text {
            let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
            let style = |size: u32| {
                ("sans-serif", size)
                    .into_font()
                    .color(&BLACK)
                    .pos(Pos::new(HPos::Left, VPos::Center))
            };
            root.draw_text(&self.title, &style(17), (8, (TITLE_H / 2) as i32))
                .map_err(|e| draw(e.to_string()))?;
            let mut x = w as i32 - 8;
            for (label, (r, g, b)) in self.legend.iter().rev() {
                let text_w = (label.chars().count() as i32) * 7;
                x -= text_w + 22;
                let y = (TITLE_H / 2) as i32;
                root.draw(&Rectangle::new(
                    [(x, y - 6), (x + 14, y + 6)],
                    RGBColor(*r, *g, *b).filled(),
                ))
                .map_err(|e| draw(e.to_string()))?;
                root.draw_text(label, &style(13), (x + 18, y))
                    .map_err(|e| draw(e.to_string()))?;
                x -= 10;
            }
            for (k, t) in self.tiles.iter().enumerate() {
                let (x0, y0) = origin(k);
                root.draw_text(
                    &t.caption,
                    &style(12),
                    (x0 as i32 + 6, (y0 + CAPTION_H / 2) as i32),
                )
                .map_err(|e| draw(e.to_string()))?;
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
    fn a_mosaic_keeps_each_tile_under_its_caption() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.png");
        let tile = |v: u8| Tile {
            caption: format!("tile {v}"),
            width: 30,
            height: 20,
            rgb: vec![v; 30 * 20 * 3],
        };
        let m = Mosaic {
            title: "three tiles".into(),
            columns: 2,
            tiles: vec![tile(10), tile(100), tile(200)],
            legend: vec![("reference".into(), (40, 90, 200))],
        };
        assert_eq!(m.size(), (60, TITLE_H + 2 * (20 + CAPTION_H)));
        m.write_png(&path).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        reader.next_frame(&mut buf).unwrap();
        let at = |x: u32, y: u32| buf[3 * (y * 60 + x) as usize];
        // A tile's last row, where no caption reaches.
        let y = TITLE_H + CAPTION_H + 19;
        assert_eq!((at(29, y), at(59, y)), (10, 100));
        assert_eq!(at(29, y + 20 + CAPTION_H), 200);
        assert_eq!(at(59, y + 20 + CAPTION_H), 255, "no fourth tile");
        let bad = Mosaic {
            tiles: vec![Tile {
                rgb: vec![0; 5],
                ..tile(1)
            }],
            ..m
        };
        assert!(
            bad.write_png(&path)
                .unwrap_err()
                .to_string()
                .contains("tile `tile 1`")
        );
    }
}
