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
fn the_windows_pca_is_the_plane_they_lie_in_and_refuses_a_broken_window() {
    // Windows on a tilted ellipse in 3-D: two axes carry all the variance, the first (the
    // ellipse's long one, radius 3) nine times the second's (radius 1).
    let rows: Vec<Vec<f64>> = (0..60)
        .map(|i| {
            let t = f64::from(i) * std::f64::consts::TAU / 60.0;
            let (u, v) = (3.0 * t.cos(), t.sin());
            vec![u, v / 2f64.sqrt(), v / 2f64.sqrt()]
        })
        .collect();
    let (points, share) = pca2(&rows).unwrap();
    assert!(
        (share[0] - 0.9).abs() < 1e-9 && (share[1] - 0.1).abs() < 1e-9,
        "{share:?}"
    );
    // The projections keep every window's distance from the centre.
    for (row, p) in rows.iter().zip(&points) {
        let r = row.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((p[0].hypot(p[1]) - r).abs() < 1e-9);
    }
    assert_eq!(pca2(&[]).unwrap().0.len(), 0);
    let broken = vec![vec![0.0, 1.0, 2.0], vec![0.0, f64::NAN, 2.0]];
    assert!(matches!(pca2(&broken), Err(GapError::Pca(_))));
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
