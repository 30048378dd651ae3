//! Every term on constructed executions whose answers are known by hand.

use super::*;
use gentrack_robot::constants::NUM_JOINTS;
use nalgebra::UnitQuaternion;

/// A reference walking along x at 0.6 m/s for `n` frames at 30 FPS, joints on a slow sine.
fn walk(n: usize) -> Clip {
    Clip {
        fps: 30.0,
        root_pos: (0..n)
            .map(|t| Vector3::new(0.02 * t as f64, 0.0, 0.78))
            .collect(),
        root_rot: vec![UnitQuaternion::identity(); n],
        joints: (0..n)
            .map(|t| std::array::from_fn(|j| 0.3 * ((t + j) as f64 * 0.1).sin()))
            .collect(),
        scene: Vec::new(),
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn a_perfect_execution_scores_zero() {
    let r = walk(40);
    let s = ExecScore::new(&r, &r).unwrap();
    assert_eq!(
        s,
        ExecScore {
            completion: 1.0,
            max_joint_error_rad: 0.0,
            root_traj_error_m: 0.0,
            root_disp_error_m: 0.0,
            fall_frame: None,
            s_exec: 0.0
        }
    );
    assert_eq!(s.reward(), 0.0);
}

#[test]
fn the_joint_term_is_the_worst_frames_mean_and_wraps() {
    let r = walk(20);
    let mut e = r.clone();
    // Every joint 0.1 rad off everywhere, and at frame 7 one joint a full 1.45 rad more.
    for q in &mut e.joints {
        q.iter_mut().for_each(|v| *v += 0.1);
    }
    e.joints[7][3] += 1.45;
    let s = ExecScore::new(&r, &e).unwrap();
    assert!(close(s.max_joint_error_rad, 0.1 + 1.45 / 29.0), "{s:?}");
    assert!(close(s.s_exec, s.max_joint_error_rad));
    // An angle just past +pi against one just past -pi is 0.1 rad apart, not 2 pi - 0.1.
    let mut wrapped = r.clone();
    let mut across = r.clone();
    wrapped
        .joints
        .iter_mut()
        .for_each(|q| *q = [std::f64::consts::PI - 0.05; NUM_JOINTS]);
    across
        .joints
        .iter_mut()
        .for_each(|q| *q = [-std::f64::consts::PI + 0.05; NUM_JOINTS]);
    assert!(close(
        ExecScore::new(&wrapped, &across)
            .unwrap()
            .max_joint_error_rad,
        0.1
    ));
    // Saturation: 3 rad everywhere costs the cap, 2.
    let mut far = r.clone();
    far.joints.iter_mut().for_each(|q| *q = [3.0; NUM_JOINTS]);
    let mut zero = r.clone();
    zero.joints.iter_mut().for_each(|q| *q = [0.0; NUM_JOINTS]);
    let s = ExecScore::new(&zero, &far).unwrap();
    assert!(
        close(s.max_joint_error_rad, 3.0) && close(s.s_exec, 2.0),
        "{s:?}"
    );
}

#[test]
fn the_root_terms_align_the_start_and_measure_drift() {
    let r = walk(11);
    // Started 1 m to the side and 3 m behind: alignment removes a constant horizontal offset.
    let mut shifted = r.clone();
    shifted
        .root_pos
        .iter_mut()
        .for_each(|p| *p += Vector3::new(-3.0, 1.0, 0.0));
    let s = ExecScore::new(&r, &shifted).unwrap();
    assert!(
        close(s.root_traj_error_m, 0.0) && close(s.root_disp_error_m, 0.0),
        "{s:?}"
    );
    // Height is absolute: 5 cm lower throughout is 5 cm of trajectory error, no displacement.
    let mut low = r.clone();
    low.root_pos.iter_mut().for_each(|p| p.z -= 0.05);
    let s = ExecScore::new(&r, &low).unwrap();
    assert!(close(s.root_traj_error_m, 0.05) && close(s.root_disp_error_m, 0.0));
    // Walking at half speed: at frame t it is 0.01 t m short; over frames 0..=10 the mean is
    // 0.05 m and the displacement 0.1 m short.
    let mut slow = r.clone();
    for (t, p) in slow.root_pos.iter_mut().enumerate() {
        p.x = 0.01 * t as f64;
    }
    let s = ExecScore::new(&r, &slow).unwrap();
    assert!(close(s.root_traj_error_m, 0.05), "{s:?}");
    assert!(close(s.root_disp_error_m, 0.1), "{s:?}");
    assert!(close(s.s_exec, 0.05 / 0.5 + 0.5 * 0.1 / 0.5), "{s:?}");
    // Standing still where 20 m were asked: both root terms saturate.
    let long = walk(1001);
    let mut still = long.clone();
    still.root_pos.iter_mut().for_each(|p| p.x = 0.0);
    let s = ExecScore::new(&long, &still).unwrap();
    assert!(close(s.root_disp_error_m, 20.0), "{s:?}");
    assert!(close(s.s_exec, 2.0 + 0.5 * 2.0), "{s:?}");
}

/// `r` with the pelvis 0.5 m low and every joint 0.4 rad off from frame `from` on: a fall.
fn fallen_from(r: &Clip, from: usize) -> Clip {
    let mut e = r.clone();
    for t in from..e.frames() {
        e.root_pos[t].z -= 0.5;
        e.joints[t].iter_mut().for_each(|q| *q += 0.4);
    }
    e
}

#[test]
fn a_fall_charges_completion_the_indicator_and_the_frames_after_it() {
    let r = walk(60);
    // Tracked perfectly for 45 frames, then down for the last 15 (half a second, to the end).
    let s = ExecScore::new(&r, &fallen_from(&r, 45)).unwrap();
    assert_eq!(s.fall_frame, Some(45));
    assert!(s.fell() && close(s.completion, 0.75), "{s:?}");
    // The frames after the fall are charged: the joints' worst frame and a quarter of the
    // frames 0.5 m low.
    assert!(close(s.max_joint_error_rad, 0.4), "{s:?}");
    assert!(close(s.root_traj_error_m, 0.125), "{s:?}");
    assert!(close(s.root_disp_error_m, 0.0), "{s:?}");
    assert!(close(s.s_exec, 0.25 + 0.4 + 0.125 / 0.5 + 2.0), "{s:?}");
    // The earlier the fall, the worse the score; a fall on the first frame completes nothing.
    let early = ExecScore::new(&r, &fallen_from(&r, 15)).unwrap();
    assert!(early.s_exec > s.s_exec, "{early:?}");
    let at_once = ExecScore::new(&r, &fallen_from(&r, 0)).unwrap();
    assert!(at_once.completion == 0.0 && at_once.s_exec > early.s_exec);
    // The export may miss the reference's last frame: the shorter length counts.
    let mut short = r.clone();
    short.root_pos.pop();
    short.root_rot.pop();
    short.joints.pop();
    let s = ExecScore::new(&r, &short).unwrap();
    assert_eq!(s.s_exec, 0.0);
}

#[test]
fn a_stumble_the_robot_recovers_from_is_charged_as_error_not_as_a_fall() {
    let r = walk(90);
    // 0.4 s half a metre low, then tracking again: the fall-only rule of Succ would fail it at
    // frame 30 and, measuring only up to there, score it 1 + 2 + 0; here it completed.
    let mut e = r.clone();
    for t in 30..42 {
        e.root_pos[t].z -= 0.5;
    }
    let s = ExecScore::new(&r, &e).unwrap();
    assert!(!s.fell() && s.completion == 1.0, "{s:?}");
    assert!(close(s.root_traj_error_m, 12.0 * 0.5 / 90.0), "{s:?}");
    assert!(close(s.s_exec, s.root_traj_error_m / 0.5), "{s:?}");
    // A reference that lies down asks for the low pelvis: following it down is no fall.
    let mut lying = r.clone();
    lying.root_pos[30..].iter_mut().for_each(|p| p.z = 0.2);
    let s = ExecScore::new(&lying, &lying).unwrap();
    assert_eq!(s.s_exec, 0.0);
    let s = ExecScore::new(&lying, &fallen_from(&lying, 30)).unwrap();
    assert!(!s.fell() && s.completion == 1.0, "{s:?}");
}

#[test]
fn malformed_clips_are_refused() {
    let r = walk(5);
    let mut bad = r.clone();
    bad.joints[3][0] = f64::NAN;
    assert_eq!(
        ExecScore::new(&r, &bad),
        Err(ExecScoreError::NonFinite {
            what: "execution",
            frame: 3
        })
    );
    let mut fast = r.clone();
    fast.fps = 50.0;
    assert!(matches!(
        ExecScore::new(&r, &fast),
        Err(ExecScoreError::FrameRate { .. })
    ));
    let empty = Clip {
        root_pos: vec![],
        root_rot: vec![],
        joints: vec![],
        ..r.clone()
    };
    assert_eq!(
        ExecScore::new(&empty, &r),
        Err(ExecScoreError::Empty { what: "reference" })
    );
}
