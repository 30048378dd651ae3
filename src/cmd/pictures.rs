//! A motion written as pictures (`motions export` and `generate` with `--out x.png` or
//! `--out x.apng`): the G1 rendered (`gentrack_render`) by a camera that follows its pelvis from
//! a fixed world direction, so its travel shows against the ground grid; six phases in one PNG,
//! or the whole clip as an animated PNG.

use std::path::Path;

use gentrack_motion::Clip;
use gentrack_plot::{Mosaic, Tile};
use gentrack_render::{Image, Mannequin, Posed};
use gentrack_robot::{Kinematics, Model};
use nalgebra::{Isometry3, Vector3};

/// The data and picture formats a motion can be written as, by the file's extension.
pub(crate) const MOTION_EXTENSIONS: [&str; 5] = ["npz", "csv", "mcap", "png", "apng"];

/// What `--out` accepts, for errors.
pub(crate) const MOTION_FORMATS: &str = ".npz, .csv, .mcap, .png (six phases) or .apng (animated)";

/// Phases in the PNG, its panel size, the animation's frame size and rate.
const PHASES: usize = 6;
const PANEL: (u32, u32) = (300, 300);
const FRAME: (u32, u32) = (360, 320);
const ANIMATION_FPS: f64 = 15.0;
/// The camera aims at the pelvis averaged over this window, seconds, so the view glides.
const SMOOTHING_S: f64 = 1.0;
/// The camera's direction from the robot's first heading: front-left, a three-quarter view.
const AZIMUTH_FROM_HEADING: f64 = 1.0;
const COLOR: [f64; 3] = [0.16, 0.35, 0.78];

/// The lower-case extension of `path`.
pub(crate) fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

/// Refuses an `--out` whose extension names no format, before any work.
pub(crate) fn check_motion_out(path: &Path) -> anyhow::Result<()> {
    anyhow::ensure!(
        MOTION_EXTENSIONS.contains(&extension(path).as_str()),
        "--out {}: extension must be {MOTION_FORMATS}",
        path.display()
    );
    Ok(())
}

struct Follow {
    model_kin: Kinematics,
    mannequin: Mannequin,
    azimuth: f64,
}

impl Follow {
    fn new(clip: &Clip) -> anyhow::Result<Follow> {
        let model = Model::load_g1()?;
        let first = clip.root_pose(0);
        Ok(Follow {
            model_kin: Kinematics::new(&model),
            mannequin: Mannequin::new(&model),
            azimuth: gentrack_render::heading(&first) + AZIMUTH_FROM_HEADING,
        })
    }

    fn frame(&self, clip: &Clip, t: usize, (w, h): (u32, u32)) -> Image {
        let camera = gentrack_render::following(&smoothed(clip, t), self.azimuth, w, h);
        let pose = Posed {
            root: clip.root_pose(t),
            q: clip.joints[t],
            color: COLOR,
        };
        gentrack_render::single(&self.mannequin, &self.model_kin, &pose, &camera)
    }
}

/// The pelvis position averaged over [`SMOOTHING_S`] about frame `t`.
fn smoothed(clip: &Clip, t: usize) -> Isometry3<f64> {
    let half = (0.5 * SMOOTHING_S * clip.fps).round() as usize;
    let (a, b) = (t.saturating_sub(half), (t + half).min(clip.frames() - 1));
    let mean = clip.root_pos[a..=b].iter().sum::<Vector3<f64>>() / (b - a + 1) as f64;
    Isometry3::translation(mean.x, mean.y, mean.z)
}

/// Writes `clip` as the pictures `path`'s extension asks for; `title` heads the PNG.
pub(crate) fn write_pictures(
    clip: &Clip,
    title: &str,
    path: &Path,
    quiet: bool,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        clip.frames() > 0,
        "{}: the motion has no frames",
        path.display()
    );
    let follow = Follow::new(clip)?;
    let n = clip.frames();
    if extension(path) == "apng" {
        let step = (clip.fps / ANIMATION_FPS).round().max(1.0) as usize;
        let shown: Vec<usize> = (0..n).step_by(step).collect();
        let bar = super::loss_log::step_bar("rendering", shown.len(), 0, quiet);
        let frames: Vec<Image> = shown
            .iter()
            .map(|t| {
                bar.inc(1);
                follow.frame(clip, *t, FRAME)
            })
            .collect();
        bar.finish_and_clear();
        gentrack_render::write_apng(path, &frames, clip.fps / step as f64)?;
        return Ok(());
    }
    let tiles: Vec<Tile> = (0..PHASES)
        .map(|k| {
            let t = k * (n - 1) / (PHASES - 1);
            let image = follow.frame(clip, t, PANEL);
            Tile {
                caption: format!("t = {:.2} s", t as f64 / clip.fps),
                width: image.width,
                height: image.height,
                rgb: image.rgb,
            }
        })
        .collect();
    Mosaic {
        title: title.to_owned(),
        columns: PHASES.div_ceil(2),
        tiles,
        legend: Vec::new(),
    }
    .write_png(path)?;
    Ok(())
}
