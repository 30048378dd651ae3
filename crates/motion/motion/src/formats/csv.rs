//! LAFAN1-G1 CSV (the Unitree retargeting set): no header, 30 FPS, one frame a line:
//! `x y z` (m), `qx qy qz qw`, then the 29 joint angles (rad) in canonical order, comma-separated.

use std::io::Write;
use std::path::Path;

use gentrack_robot::constants::{JOINTS, MOTION_FPS, NUM_JOINTS};

use super::ClipBuilder;
use crate::{Clip, MotionError};

const COLUMNS: usize = 7 + NUM_JOINTS;
const ROOT_COLUMNS: [&str; 7] = ["x", "y", "z", "qx", "qy", "qz", "qw"];

fn column_name(c: usize) -> &'static str {
    if c < 7 {
        ROOT_COLUMNS[c]
    } else {
        JOINTS[c - 7].name
    }
}

/// Reads a LAFAN1-G1 CSV file (30 FPS by definition of the format).
pub fn read_lafan1_csv(path: &Path) -> Result<Clip, MotionError> {
    let text = std::fs::read_to_string(path).map_err(|e| MotionError::File {
        path: path.to_owned(),
        reason: format!("cannot read: {e}"),
    })?;
    let b = ClipBuilder {
        path,
        fps: MOTION_FPS,
    };
    let mut values = Vec::new();
    for (line_no, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != COLUMNS {
            return Err(MotionError::field(
                path,
                &format!("line {}", line_no + 1),
                format!(
                    "has {} columns; expected {COLUMNS} (x y z, qx qy qz qw, 29 joints)",
                    fields.len()
                ),
            ));
        }
        for (c, f) in fields.iter().enumerate() {
            let v: f64 = f.parse().map_err(|_| {
                MotionError::field(
                    path,
                    &format!("line {} column {} ({})", line_no + 1, c + 1, column_name(c)),
                    format!("'{f}' is not a number"),
                )
            })?;
            if !v.is_finite() {
                return Err(MotionError::field(
                    path,
                    &format!("line {} column {} ({})", line_no + 1, c + 1, column_name(c)),
                    format!("value {v} is not finite"),
                ));
            }
            values.push(v);
        }
    }
    let root_pos = b.positions("x y z", &values, COLUMNS)?;
    let root_rot = values
        .chunks_exact(COLUMNS)
        .enumerate()
        .map(|(t, r)| b.quaternion("qx qy qz qw", t, [r[6], r[3], r[4], r[5]]))
        .collect::<Result<Vec<_>, _>>()?;
    let joints: Vec<f64> = values
        .chunks_exact(COLUMNS)
        .flat_map(|r| r[7..].iter().copied())
        .collect();
    let joints = b.joints("joints", &joints)?;
    b.finish("fps", root_pos, root_rot, joints, vec![])
}

/// Writes a LAFAN1-G1 CSV file atomically; a clip at another rate is resampled to 30 FPS first.
/// Numbers are written in Rust's shortest round-trip form, so reading back gives the same bits.
pub fn write_lafan1_csv(clip: &Clip, path: &Path) -> Result<(), MotionError> {
    let clip = if (clip.fps - MOTION_FPS).abs() > 1e-9 {
        clip.resample(MOTION_FPS)
    } else {
        clip.clone()
    };
    gentrack_atomic::write(path, |w| {
        for t in 0..clip.frames() {
            let p = clip.root_pos[t];
            let q = clip.root_rot[t].quaternion();
            write!(w, "{},{},{},{},{},{},{}", p.x, p.y, p.z, q.i, q.j, q.k, q.w)?;
            for v in &clip.joints[t] {
                write!(w, ",{v}")?;
            }
            writeln!(w)?;
        }
        Ok(())
    })
    .map_err(|e| MotionError::File {
        path: path.to_owned(),
        reason: format!("cannot write: {e}"),
    })
}
