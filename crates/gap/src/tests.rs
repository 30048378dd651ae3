use super::*;
use nalgebra::{UnitQuaternion, Vector3};

/// `frames` frames at 30 fps, joints at zero, the pelvis at `height`, moving along x at
/// `speed(t)` m/s.
fn clip(frames: usize, height: f64, speed: impl Fn(usize) -> f64) -> Clip {
    let mut x = 0.0;
    let mut root_pos = Vec::new();
    for t in 0..frames {
        root_pos.push(Vector3::new(x, 0.0, height));
        x += speed(t) / 30.0;
    }
    Clip {
        fps: 30.0,
        root_pos,
        root_rot: vec![UnitQuaternion::identity(); frames],
        joints: vec![[0.0; NUM_JOINTS]; frames],
        scene: Vec::new(),
    }
}

#[test]
fn a_window_reports_its_height_clearance_and_peak_speed() {
    let model = Model::load_g1().unwrap();
    let kin = Kinematics::new(&model);
    let slow_then_fast = |t: usize| if t < 15 { 1.0 } else { 2.0 };
    let low = window_stats(&clip(30, 0.80, slow_then_fast), &model, &kin).unwrap();
    assert!((low.root_height_m - 0.80).abs() < 1e-12, "{low:?}");
    assert!((low.peak_root_speed_mps - 2.0).abs() < 1e-9, "{low:?}");
    // Raised 10 cm, the feet clear the ground by 10 cm more; the shape is the same.
    let high = window_stats(&clip(30, 0.90, slow_then_fast), &model, &kin).unwrap();
    assert!((high.foot_clearance_m - low.foot_clearance_m - 0.10).abs() < 1e-9);
    assert!((high.jerk_mps3 - low.jerk_mps3).abs() < 1e-9);
    // Standing straight with the pelvis at 0.8 m the soles are well off the ground (the G1's
    // legs are shorter than that), so the clearance is positive.
    assert!(low.foot_clearance_m > 0.0);
}

#[test]
fn pca_finds_the_line_the_windows_lie_on() {
    let rows: Vec<Vec<f64>> = (0..40)
        .map(|i| {
            let s = f64::from(i) * 0.1;
            vec![s, 2.0 * s, -s + 1e-4 * (f64::from(i) * 1.7).sin()]
        })
        .collect();
    let (points, share) = pca2(&rows).unwrap();
    assert!(share[0] > 0.999 && share[1] < 1e-3, "{share:?}");
    // Along the line, distances are kept: |row_i - row_j| = |p_i - p_j| on the first axis.
    let d_rows = (rows[30][0] - rows[10][0]) * 6f64.sqrt();
    assert!(((points[30][0] - points[10][0]).abs() - d_rows).abs() < 1e-3);
    assert_eq!(pca2(&[]).unwrap().0.len(), 0);
}

#[test]
fn a_density_integrates_to_one_over_its_range() {
    let values: Vec<f64> = (0..100).map(|i| f64::from(i) / 10.0).collect();
    let d = density(&values, 0.0, 10.0, 20);
    let width = 0.5;
    assert!((d.iter().map(|(_, p)| p * width).sum::<f64>() - 1.0).abs() < 1e-12);
    assert!((d[0].0 - 0.25).abs() < 1e-12, "bin centres");
    // Uniform values: every bin the same.
    assert!(d.iter().all(|(_, p)| (p - 0.1).abs() < 1e-12), "{d:?}");
}

#[test]
fn paired_windows_show_a_raised_execution_and_stop_at_the_fall() {
    let model = Model::load_g1().unwrap();
    let reference = clip(90, 0.75, |_| 0.5);
    let execution = clip(90, 0.80, |_| 0.5);
    let pair = |executed_frames| Pair {
        reference: reference.clone(),
        execution: execution.clone(),
        executed_frames,
    };
    let report = gap(&[pair(90)], &model).unwrap();
    // 30-frame windows every 15 frames over 90 frames: starts 0, 15, 30, 45, 60.
    assert_eq!(report.windows, 5);
    let height = &report.statistics[2];
    assert_eq!(height.name, "root height");
    assert!((height.execution_mean - height.reference_mean - 0.05).abs() < 1e-9);
    assert!(report.relative_pca_gap > 0.0);
    // A fall at frame 50 leaves the windows starting at 0 and 15.
    assert_eq!(gap(&[pair(50)], &model).unwrap().windows, 2);
    assert!(matches!(gap(&[pair(20)], &model), Err(GapError::NoWindow)));
    let mut other = pair(90);
    other.execution = other.execution.resample(50.0);
    assert!(matches!(
        gap(&[other], &model),
        Err(GapError::Pair { pair: 0, .. })
    ));
}
