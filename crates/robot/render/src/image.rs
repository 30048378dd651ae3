//! RGB images, their PNG files, and animated PNG.

use std::path::{Path, PathBuf};

/// Why a picture could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: encoding PNG: {reason}")]
    Encode { path: PathBuf, reason: String },
    #[error("{path}: {reason}")]
    Frames { path: PathBuf, reason: String },
}

/// An 8-bit RGB image, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl Image {
    /// An image of one colour.
    pub fn filled(width: u32, height: u32, color: [u8; 3]) -> Image {
        Image {
            width,
            height,
            rgb: color
                .iter()
                .copied()
                .cycle()
                .take(3 * (width * height) as usize)
                .collect(),
        }
    }

    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = 3 * (y * self.width + x) as usize;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    pub fn png_bytes(&self) -> Result<Vec<u8>, String> {
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
            writer
                .write_image_data(&self.rgb)
                .map_err(|e| e.to_string())?;
        }
        Ok(out)
    }

    /// Writes the image as a PNG, atomically (no half-written file on a crash).
    pub fn write_png(&self, path: &Path) -> Result<(), RenderError> {
        let bytes = self.png_bytes().map_err(|reason| RenderError::Encode {
            path: path.to_owned(),
            reason,
        })?;
        gentrack_atomic::write_bytes(path, &bytes).map_err(|source| RenderError::Io {
            path: path.to_owned(),
            source,
        })
    }
}

/// Writes `frames` (all one size) as an animated PNG playing at `fps`, looping, atomically.
pub fn write_apng(path: &Path, frames: &[Image], fps: f64) -> Result<(), RenderError> {
    let frames_error = |reason: String| RenderError::Frames {
        path: path.to_owned(),
        reason,
    };
    let Some(first) = frames.first() else {
        return Err(frames_error("an animation needs at least one frame".into()));
    };
    if let Some(k) = frames
        .iter()
        .position(|f| (f.width, f.height) != (first.width, first.height))
    {
        return Err(frames_error(format!(
            "frame {k} is {}x{}, the first {}x{}",
            frames[k].width, frames[k].height, first.width, first.height
        )));
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(frames_error(format!("fps must be positive, got {fps}")));
    }
    let encode = |e: png::EncodingError| RenderError::Encode {
        path: path.to_owned(),
        reason: e.to_string(),
    };
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, first.width, first.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder
            .set_animated(frames.len() as u32, 0)
            .map_err(encode)?;
        // The delay as a fraction: centiseconds keep 30 and 50 FPS close enough.
        let delay = (100.0 / fps).round().clamp(1.0, f64::from(u16::MAX)) as u16;
        encoder.set_frame_delay(delay, 100).map_err(encode)?;
        let mut writer = encoder.write_header().map_err(encode)?;
        for f in frames {
            writer.write_image_data(&f.rgb).map_err(encode)?;
        }
        writer.finish().map_err(encode)?;
    }
    gentrack_atomic::write_bytes(path, &out).map_err(|source| RenderError::Io {
        path: path.to_owned(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_animation_reads_back_frame_by_frame() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.apng");
        let frames: Vec<Image> = (0..3u8)
            .map(|k| Image::filled(4, 3, [80 * k, 0, 0]))
            .collect();
        write_apng(&path, &frames, 25.0).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let info = reader.info();
        let control = info.animation_control.expect("an animated PNG");
        assert_eq!(control.num_frames, 3);
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        for k in 0..3u8 {
            let frame = reader.next_frame(&mut buf).unwrap();
            assert_eq!(buf[..frame.buffer_size()][0], 80 * k, "frame {k}");
        }
        let fc = reader.info().frame_control.unwrap();
        assert_eq!((fc.delay_num, fc.delay_den), (4, 100));
        let bad = write_apng(
            &path,
            &[frames[0].clone(), Image::filled(2, 2, [0; 3])],
            25.0,
        );
        assert!(bad.unwrap_err().to_string().contains("frame 1 is 2x2"));
        assert!(write_apng(&path, &[], 25.0).is_err());
    }
}
