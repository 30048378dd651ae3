use super::*;

/// A walking-like reference: the pelvis moves forward and bobs, the bodies swing about it.
fn reference(frames: usize) -> Trajectory {
    let fps = protocol::EXPORT_FPS;
    let frames = (0..frames)
        .map(|t| {
            let s = t as f64 / fps;
            let pelvis = Point3::new(0.8 * s, 0.1 * s.sin(), 0.78 + 0.02 * (4.0 * s).sin());
            std::array::from_fn(|b| {
                if b == 0 {
                    return pelvis;
                }
                let phase = b as f64 + 3.0 * s;
                pelvis
                    + Vector3::new(
                        0.2 * phase.cos(),
                        0.15 * phase.sin(),
                        -0.4 + 0.05 * b as f64,
                    )
            })
        })
        .collect();
    Trajectory { fps, frames }
}

fn moved(t: &Trajectory, by: Vector3<f64>) -> Trajectory {
    Trajectory {
        fps: t.fps,
        frames: t.frames.iter().map(|f| f.map(|p| p + by)).collect(),
    }
}

#[test]
fn a_trajectory_30_cm_low_fails_and_its_errors_are_the_offset() {
    let r = reference(90);
    let m = evaluate(&r, &moved(&r, Vector3::new(0.0, 0.0, -0.3))).unwrap();
    assert!(m.fell);
    assert_eq!(m.first_fall_frame, Some(0));
    assert!((m.max_height_error_m - 0.3).abs() < 1e-12);
    assert!(m.mpjpe_mm() < 1e-9, "{}", m.mpjpe_mm());
    assert!((m.e_g_mm() - 300.0).abs() < 1e-9, "{}", m.e_g_mm());
    // 20 cm low is not a fall.
    let m = evaluate(&r, &moved(&r, Vector3::new(0.0, 0.0, -0.2))).unwrap();
    assert!(!m.fell);
}

#[test]
fn a_pure_translation_has_zero_mpjpe_and_its_height_as_e_g() {
    let r = reference(60);
    let m = evaluate(&r, &moved(&r, Vector3::new(0.4, -0.3, 0.1))).unwrap();
    assert!(m.mpjpe_mm() < 1e-9);
    // x, y are aligned away at the start; the 10 cm of height is not.
    assert!((m.e_g_mm() - 100.0).abs() < 1e-9, "{}", m.e_g_mm());
    assert!(m.mpjve_mps() < 1e-9 && m.root_vel_err_mps() < 1e-9);
    assert!(!m.fell);
}

#[test]
fn a_shifted_start_is_aligned_away_but_later_drift_is_not() {
    let r = reference(60);
    let m = evaluate(&r, &moved(&r, Vector3::new(2.0, 1.0, 0.0))).unwrap();
    assert!(m.e_g_mm() < 1e-9);
    // Drifting 1 m/s sideways: E_g grows with time, the velocity errors are the drift.
    let mut e = r.clone();
    for (t, f) in e.frames.iter_mut().enumerate() {
        let d = Vector3::new(0.0, t as f64 / r.fps, 0.0);
        *f = f.map(|p| p + d);
    }
    let m = evaluate(&r, &e).unwrap();
    let mean_drift_mm = 1e3 * (0..60).map(|t| t as f64 / 30.0).sum::<f64>() / 60.0;
    assert!(
        (m.e_g_mm() - mean_drift_mm).abs() < 1e-6,
        "{} vs {mean_drift_mm}",
        m.e_g_mm()
    );
    assert!((m.root_vel_err_mps() - 1.0).abs() < 1e-9);
    assert!(m.mpjve_mps() < 1e-9, "relative velocities are unchanged");
    assert!(m.mpjpe_mm() < 1e-9);
}

#[test]
fn one_missing_endpoint_is_tolerated_two_are_not() {
    let r = reference(30);
    let mut e = r.clone();
    e.frames.pop();
    assert_eq!(evaluate(&r, &e).unwrap().frames, 29);
    e.frames.pop();
    assert_eq!(
        evaluate(&r, &e).unwrap_err(),
        MetricsError::Length {
            reference: 30,
            execution: 28
        }
    );
    let mut bad = r.clone();
    bad.frames[7][3].x = f64::NAN;
    assert_eq!(
        evaluate(&r, &bad).unwrap_err(),
        MetricsError::NonFinite {
            what: "execution",
            frame: 7
        }
    );
}

#[test]
fn pooling_weighs_frames_not_cases() {
    let short = reference(10);
    let long = reference(90);
    let a = evaluate(&short, &moved(&short, Vector3::new(0.0, 0.0, 0.3))).unwrap();
    let b = evaluate(&long, &long).unwrap();
    let mut p = Pooled::default();
    p.add(&a);
    p.add(&b);
    let s = p.summary();
    assert_eq!((s.cases, s.frames), (2, 100));
    assert_eq!(s.sr_percent, 50.0);
    // 10 frames 300 mm off and 90 exact: 30 mm, not the case mean of 150 mm.
    assert!((s.e_g_mm - 30.0).abs() < 1e-9, "{}", s.e_g_mm);
}

#[test]
fn resampling_50_to_30_fps_keeps_the_path_and_the_end() {
    // A straight line at 1 m/s sampled at 50 FPS for 131.46 s, as the dance is.
    let frames = 6574;
    let t50 = Trajectory {
        fps: 50.0,
        frames: (0..frames)
            .map(|k| [Point3::new(k as f64 / 50.0, 0.0, 0.78); BODIES])
            .collect(),
    };
    let t30 = t50.resample(30.0);
    assert_eq!(t30.len(), (131.46f64 * 30.0).floor() as usize + 1);
    for (k, f) in t30.frames.iter().enumerate() {
        assert!((f[0].x - k as f64 / 30.0).abs() < 1e-9, "frame {k}");
    }
}
