use gentrack_motion::{Clip, ValidityConfig, rep38, validity};
use gentrack_rng::Noise;
use gentrack_robot::constants::FOOT_BODIES;

use crate::caption::{Phrasing, caption, captions};
use crate::ik::Side;
use crate::program::{Base, Direction, Gait, Pace, Program, Segment, Upper, draw_program};
use crate::{Composer, Rendered};

const TORSO: usize = 15;
const LEFT_WRIST: usize = 22;
const RIGHT_WRIST: usize = 29;
const RIGHT_SHOULDER: usize = 23;

fn composer() -> Composer {
    Composer::new(gentrack_motion::g1_model().expect("G1 model (run deploy/setup.sh)"))
}

fn seg(base: Base, overlay: Option<Upper>, duration_s: f64) -> Program {
    Program {
        segments: vec![Segment {
            base,
            overlay,
            duration_s,
            amount: 1.0,
            rate: 1.0,
        }],
    }
}

fn walk(direction: Direction, turn: Option<Side>, circle: bool) -> Base {
    Base::Locomote {
        gait: Gait::Walk,
        direction,
        pace: Pace::Normal,
        turn,
        circle,
    }
}

fn valid(r: &Rendered, what: &str) {
    let reasons = validity::check_clip(
        &r.clip,
        gentrack_motion::g1().unwrap(),
        &ValidityConfig::default(),
    );
    assert!(reasons.is_empty(), "{what}: {reasons:?}");
    assert!(
        r.worst_foot_error_m < 0.01,
        "{what}: soles missed their plan by {:.1} mm",
        r.worst_foot_error_m * 1e3
    );
}

fn heading_change(clip: &Clip) -> f64 {
    let (m, _) = rep38::encode(clip);
    let last = m.data.last().unwrap();
    let r = rep38::rotation_from_r6(&last[rep38::R6..rep38::R6 + 6]).unwrap();
    r[(1, 0)].atan2(r[(0, 0)])
}

/// Horizontal speed of each sole on the frames where it rests on the floor.
fn planted_sole_speeds(c: &Composer, clip: &Clip) -> Vec<f64> {
    let pos = clip.body_positions(gentrack_motion::g1().unwrap());
    let mut out = Vec::new();
    for t in 1..pos.len() {
        for f in FOOT_BODIES {
            let (a, b) = (pos[t - 1][f], pos[t][f]);
            if a.z < c.sole_z() + 1e-3 && b.z < c.sole_z() + 1e-3 {
                out.push((b - a).xy().norm() * clip.fps);
            }
        }
    }
    out
}

#[test]
fn every_action_renders_a_valid_clip_with_soles_where_planned() {
    let c = composer();
    let bases = [
        Base::Stand,
        walk(Direction::Forward, None, false),
        walk(Direction::Backward, Some(Side::Left), false),
        walk(Direction::Left, None, false),
        walk(Direction::Right, None, false),
        walk(Direction::Forward, Some(Side::Right), true),
        Base::Locomote {
            gait: Gait::Jog,
            direction: Direction::Forward,
            pace: Pace::Fast,
            turn: None,
            circle: false,
        },
        Base::Locomote {
            gait: Gait::Run,
            direction: Direction::Forward,
            pace: Pace::Fast,
            turn: Some(Side::Left),
            circle: false,
        },
        Base::TurnInPlace {
            side: Side::Right,
            degrees: 360.0,
        },
        Base::Squat { repeats: 2 },
        Base::Lunge { side: Side::Left },
        Base::Bow,
        Base::Kick { side: Side::Right },
        Base::Lean { side: Side::Left },
        Base::Twist,
        Base::OneLeg { side: Side::Left },
        Base::Jump { forward: true },
    ];
    for b in bases {
        valid(&c.render(&seg(b, None, 4.0)), &b.label());
    }
    let uppers = [
        Upper::Wave { side: None },
        Upper::Reach {
            side: Some(Side::Left),
            up: true,
        },
        Upper::Raise { side: None },
        Upper::Punch,
        Upper::Clap,
        Upper::Point { side: Side::Right },
        Upper::ArmCircles,
    ];
    for u in uppers {
        let r = c.render(&seg(walk(Direction::Forward, None, false), Some(u), 4.0));
        valid(&r, &u.label());
    }
}

#[test]
fn planted_soles_do_not_skate_and_locomotion_goes_where_it_says() {
    let c = composer();
    let cases = [
        (Direction::Forward, 1.0, 0.0),
        (Direction::Backward, -1.0, 0.0),
        (Direction::Left, 0.0, 1.0),
        (Direction::Right, 0.0, -1.0),
    ];
    for (d, fx, fy) in cases {
        let clip = c.render(&seg(walk(d, None, false), None, 5.0)).clip;
        let speeds = planted_sole_speeds(&c, &clip);
        assert!(speeds.len() > 100, "{d:?}: {} planted frames", speeds.len());
        let worst = speeds.iter().cloned().fold(0.0, f64::max);
        assert!(worst < 0.01, "{d:?}: a planted sole slid at {worst:.3} m/s");
        let moved = clip.root_pos.last().unwrap() - clip.root_pos[0];
        let along = moved.x * fx + moved.y * fy;
        assert!(along > 1.0, "{d:?}: moved {moved:?}");
        assert!(
            (moved.x * fy - moved.y * fx).abs() < 0.2,
            "{d:?}: drifted {moved:?}"
        );
    }
}

#[test]
fn turns_and_circles_change_heading_by_what_they_say() {
    let c = composer();
    let turn = |side, degrees| {
        heading_change(
            &c.render(&seg(Base::TurnInPlace { side, degrees }, None, 3.0))
                .clip,
        )
        .to_degrees()
    };
    assert!((turn(Side::Left, 90.0) - 90.0).abs() < 3.0);
    assert!((turn(Side::Right, 90.0) + 90.0).abs() < 3.0);
    assert!((turn(Side::Left, 180.0).abs() - 180.0).abs() < 3.0);
    let circle = c
        .render(&seg(
            walk(Direction::Forward, Some(Side::Left), true),
            None,
            7.0,
        ))
        .clip;
    let total: f64 = circle
        .root_rot
        .windows(2)
        .map(|w| {
            let d = rep38::heading(&w[1]) - rep38::heading(&w[0]);
            (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
        })
        .sum();
    assert!(
        total.to_degrees() > 280.0,
        "a left circle turned {:.0} deg",
        total.to_degrees()
    );
}

#[test]
fn arm_and_whole_body_actions_move_the_body_parts_they_name() {
    let c = composer();
    let kin = gentrack_motion::g1().unwrap();
    let mid = |p: &Program| {
        let clip = c.render(p).clip;
        let t = clip.frames() / 2;
        kin.body_positions(&clip.root_pose(t), &clip.joints[t])
    };
    let wave = mid(&seg(
        Base::Stand,
        Some(Upper::Wave {
            side: Some(Side::Left),
        }),
        3.0,
    ));
    assert!(
        wave[LEFT_WRIST].z > wave[TORSO].z + 0.3,
        "left wrist not raised"
    );
    assert!(
        wave[RIGHT_WRIST].z < wave[TORSO].z,
        "right wrist raised too"
    );
    let reach = mid(&seg(
        Base::Stand,
        Some(Upper::Reach {
            side: Some(Side::Right),
            up: false,
        }),
        3.0,
    ));
    let fwd = reach[RIGHT_WRIST] - reach[RIGHT_SHOULDER];
    assert!(
        fwd.x > 0.3 && fwd.z.abs() < 0.15,
        "right hand not out in front: {fwd:?}"
    );

    let squat = c.render(&seg(Base::Squat { repeats: 1 }, None, 3.0)).clip;
    let low = squat
        .root_pos
        .iter()
        .map(|p| p.z)
        .fold(f64::INFINITY, f64::min);
    assert!(
        low < c.standing_pelvis_z() - 0.2,
        "squat bottomed at {low:.2} m"
    );

    let one = c
        .render(&seg(Base::OneLeg { side: Side::Right }, None, 3.0))
        .clip;
    let pos = one.body_positions(kin);
    let lifted = pos
        .iter()
        .filter(|p| p[FOOT_BODIES[1]].z > c.sole_z() + 0.15)
        .count();
    let other_down = pos.iter().all(|p| p[FOOT_BODIES[0]].z < c.sole_z() + 1e-3);
    assert!(
        lifted as f64 / one.fps > 0.8 && other_down,
        "right foot up {lifted} frames"
    );

    let jump = c
        .render(&seg(Base::Jump { forward: false }, None, 2.0))
        .clip;
    let model = gentrack_motion::g1_model().unwrap();
    let airborne = jump
        .body_poses(kin)
        .iter()
        .filter(|p| model.lowest_collider_z(&p[..]) > 0.05)
        .count();
    assert!(airborne >= 3, "a jump left the floor for {airborne} frames");
}

#[test]
fn random_programs_are_valid_and_a_seed_fixes_program_clip_and_caption() {
    let c = composer();
    for k in 0..40 {
        let mut n = Noise::fork(11, k);
        let p = draw_program(&mut n);
        assert!(p.duration_s() <= crate::program::MAX_PROGRAM_S + 1e-9);
        valid(&c.render(&p), &p.key());
    }
    let draw = || {
        let mut n = Noise::new(5);
        let p = draw_program(&mut n);
        let text = caption(&p, &mut n, Phrasing::Train);
        (c.render(&p).clip, text, p)
    };
    let (a, b) = (draw(), draw());
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, b.1);
    assert_eq!(a.2, b.2);
}

#[test]
fn held_out_phrasings_never_appear_in_training_captions() {
    let mut train = std::collections::HashSet::new();
    let mut held = std::collections::HashSet::new();
    for k in 0..600 {
        let p = draw_program(&mut Noise::fork(3, k));
        let mut n = Noise::fork(4, k);
        train.extend(captions(&p, &mut n, Phrasing::Train, 4));
        held.insert(caption(&p, &mut n, Phrasing::HeldOut));
    }
    assert!(
        train.len() > 1500,
        "{} distinct training captions",
        train.len()
    );
    assert!(train.is_disjoint(&held));
    for word in [
        "The humanoid",
        "unhurriedly",
        "remain upright",
        "applaud",
        "afterwards",
    ] {
        assert!(
            !train.iter().any(|c| c.contains(word)),
            "`{word}` in a training caption"
        );
    }
    assert!(held.iter().any(|c| c.starts_with("The humanoid")));
}

#[test]
fn captions_conjugate_and_name_what_the_program_does() {
    let p = Program {
        segments: vec![
            Segment {
                base: walk(Direction::Forward, None, false),
                overlay: Some(Upper::Wave {
                    side: Some(Side::Left),
                }),
                duration_s: 3.0,
                amount: 1.0,
                rate: 1.0,
            },
            Segment {
                base: Base::TurnInPlace {
                    side: Side::Right,
                    degrees: 90.0,
                },
                overlay: None,
                duration_s: 2.0,
                amount: 1.0,
                rate: 1.0,
            },
        ],
    };
    let mut n = Noise::new(0);
    let all = captions(&p, &mut n, Phrasing::Train, 40);
    assert!(all.len() >= 10);
    for c in &all {
        assert!(
            c.ends_with('.') && c.chars().next().unwrap().is_uppercase(),
            "{c}"
        );
        assert!(c.contains("left") && c.contains("right"), "{c}");
        assert!(!c.contains('{') && !c.contains("  "), "{c}");
    }
    assert!(
        all.iter().any(|c| c.contains("while waving the left")),
        "{all:?}"
    );
    assert!(
        all.iter()
            .any(|c| c.starts_with("Walk") || c.starts_with("Stroll")),
        "{all:?}"
    );
    assert_eq!(p.key(), "walk forward + wave left | turn right 90");
}

fn words(s: &str) -> impl Iterator<Item = String> + '_ {
    s.split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_lowercase)
}

#[test]
fn widened_captions_keep_what_they_say_and_use_no_held_out_phrasing() {
    use crate::widen::{widen, widened};
    use std::collections::BTreeSet;
    let mut n = Noise::new(3);
    let mut train: Vec<String> = Vec::new();
    let mut held_out = BTreeSet::new();
    for _ in 0..400 {
        let prog = draw_program(&mut n);
        train.extend(captions(&prog, &mut n, Phrasing::Train, 3));
        held_out.extend(words(&caption(&prog, &mut n, Phrasing::HeldOut)));
    }
    let train_words: BTreeSet<String> = train.iter().flat_map(|c| words(c)).collect();
    let held_only: BTreeSet<&String> = held_out.difference(&train_words).collect();
    assert!(
        held_only.contains(&"afterwards".to_owned())
            && held_only.contains(&"unhurriedly".to_owned()),
        "{held_only:?}"
    );
    // Words a rewriting may replace: subjects, connectors, articles, number words, pace adverbs.
    let replaceable: BTreeSet<&str> = [
        "a",
        "the",
        "person",
        "robot",
        "someone",
        "humanoid",
        "then",
        "after",
        "that",
        "and",
        "three",
        "two",
        "twice",
        "ninety",
        "full",
        "circle",
        "slowly",
        "quickly",
        "briskly",
        "leisurely",
    ]
    .into();
    let mut changed = 0;
    let mut seen = BTreeSet::new();
    for c in &train {
        let w = widen(c, &mut n);
        if std::env::var("SHOW").is_ok() {
            eprintln!("{c}  =>  {w}");
        }
        changed += usize::from(&w != c);
        seen.insert(w.clone());
        let new: BTreeSet<String> = words(&w).collect();
        for word in words(&w) {
            assert!(
                !held_only.contains(&word),
                "`{word}` of the held-out phrasings in {w:?}"
            );
        }
        for word in words(c).filter(|x| !replaceable.contains(x.as_str())) {
            assert!(new.contains(&word), "{c:?} -> {w:?} lost `{word}`");
        }
        let sides = |s: &str| words(s).filter(|x| x == "left" || x == "right").count();
        assert_eq!(sides(c), sides(&w), "{c:?} -> {w:?}");
        assert!(
            !w.contains("  ") && !w.contains(",,") && !w.contains(". ."),
            "{w:?}"
        );
    }
    assert!(
        changed * 10 >= train.len() * 9,
        "{changed} of {} rewritten",
        train.len()
    );
    assert!(
        seen.len() * 10 >= train.len() * 9,
        "{} distinct of {}",
        seen.len(),
        train.len()
    );
    // What people type: other subjects, requests, digits, lower case, no full stop.
    let all = seen.iter().cloned().collect::<Vec<_>>().join("\n");
    for form in ["A man ", "Please ", "3 ", "\n", "First, ", ". Then "] {
        assert!(all.contains(form), "no `{form}` in the rewritings");
    }
    assert!(seen.iter().any(|w| !w.ends_with('.')));
    // Several rewritings of one motion's captions: distinct, none a template's.
    let extra = widened(&train[..3], &mut n, 2);
    assert_eq!(extra.len(), 2);
    assert!(extra[0] != extra[1] && extra.iter().all(|e| !train[..3].contains(e)));
}

#[test]
fn reworded_captions_use_words_no_caption_writes_and_keep_the_rest() {
    use crate::reword::{REWORDINGS, reword};
    use crate::widen::widened;
    use std::collections::BTreeSet;
    let mut n = Noise::new(11);
    let mut train: Vec<String> = Vec::new();
    let mut every_word = BTreeSet::new();
    for _ in 0..400 {
        let prog = draw_program(&mut n);
        let c = captions(&prog, &mut n, Phrasing::Train, 3);
        let wide = widened(&c, &mut n, 3);
        every_word.extend(words(&caption(&prog, &mut n, Phrasing::HeldOut)));
        every_word.extend(c.iter().chain(&wide).flat_map(|x| words(x)));
        train.extend(c);
        train.extend(wide);
    }
    let synonyms: BTreeSet<String> = REWORDINGS.iter().flat_map(|(_, to)| words(to)).collect();
    let read: Vec<&String> = synonyms.intersection(&every_word).collect();
    assert!(read.is_empty(), "captions already write {read:?}");
    let swapped: BTreeSet<&str> = REWORDINGS.iter().map(|(from, _)| *from).collect();
    let mut changed = 0;
    for c in &train {
        let Some(r) = reword(c) else {
            assert!(words(c).all(|w| !swapped.contains(w.as_str())), "{c:?}");
            continue;
        };
        changed += 1;
        assert_ne!(&r, c);
        // Word for word: every word kept or swapped for its synonym, punctuation and case kept.
        let (before, after): (Vec<String>, Vec<String>) = (words(c).collect(), words(&r).collect());
        assert_eq!(before.len(), after.len(), "{c:?} -> {r:?}");
        for (b, a) in before.iter().zip(&after) {
            let expect = REWORDINGS
                .iter()
                .find(|(from, _)| from == b)
                .map_or(b.as_str(), |(_, to)| to);
            assert_eq!(a, expect, "{c:?} -> {r:?}");
        }
        assert_eq!(
            c.starts_with(char::is_uppercase),
            r.starts_with(char::is_uppercase),
            "{c:?} -> {r:?}"
        );
        assert_eq!(c.ends_with('.'), r.ends_with('.'));
    }
    assert!(
        changed * 10 >= train.len() * 7,
        "{changed} of {} reworded",
        train.len()
    );
    assert_eq!(reword("Clap the hands."), None);
    assert_eq!(
        reword("A person walks forward, then jumps.").as_deref(),
        Some("A human strides onward, subsequently springs.")
    );
}
