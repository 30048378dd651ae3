//! Captions for composed motions, from varied phrasings.
//!
//! A phrasing is a template whose verbs are marked `{verb}` and conjugated together: third person
//! after a subject ("A person walks forward"), the base form for an instruction ("Walk forward"),
//! or the gerund inside an overlay ("... while waving the left hand"). Every list of alternatives
//! ends with one that only held-out captions use, and so do the subjects and the connectors: a
//! test prompt can then be worded in a way no training caption was.

use gentrack_rng::Noise;

use crate::ik::Side;
use crate::program::{Base, Direction, Gait, Pace, Program, Segment, Upper};

/// Which phrasings a caption may use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phrasing {
    /// Every alternative but the last of each list.
    Train,
    /// The last alternative of each list that has more than one.
    HeldOut,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Form {
    Third,
    Base,
    Gerund,
}

/// Verbs whose final consonant doubles before -ing.
const DOUBLING: [&str; 11] = [
    "run", "jog", "clap", "step", "hop", "spin", "squat", "stop", "skip", "trot", "jab",
];

fn conjugate(verb: &str, form: Form) -> String {
    match form {
        Form::Base => verb.to_owned(),
        Form::Third => {
            if ["s", "sh", "ch", "x", "z", "o"]
                .iter()
                .any(|e| verb.ends_with(e))
            {
                format!("{verb}es")
            } else if verb.ends_with('y') && !verb.ends_with("ay") && !verb.ends_with("ey") {
                format!("{}ies", &verb[..verb.len() - 1])
            } else {
                format!("{verb}s")
            }
        }
        Form::Gerund => {
            if DOUBLING.contains(&verb) {
                format!("{verb}{}ing", &verb[verb.len() - 1..])
            } else if verb.ends_with('e') && !verb.ends_with("ee") {
                format!("{}ing", &verb[..verb.len() - 1])
            } else {
                format!("{verb}ing")
            }
        }
    }
}

/// Fills a template's `{verb}` marks in one form.
fn render(template: &str, form: Form) -> String {
    let mut out = String::with_capacity(template.len() + 8);
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..].find('}').map_or(rest.len(), |c| open + c);
        out.push_str(&conjugate(&rest[open + 1..close], form));
        rest = &rest[(close + 1).min(rest.len())..];
    }
    out.push_str(rest);
    out
}

/// One alternative of a list under a phrasing regime.
fn choose<'a>(n: &mut Noise, list: &[&'a str], phrasing: Phrasing) -> &'a str {
    match (list.len(), phrasing) {
        (1, _) => list[0],
        (len, Phrasing::Train) => list[n.below(len - 1)],
        (len, Phrasing::HeldOut) => list[len - 1],
    }
}

fn side_word(s: Side) -> &'static str {
    s.word()
}

/// The template of a base action.
fn base_template(b: &Base, n: &mut Noise, p: Phrasing) -> String {
    match *b {
        Base::Stand => choose(
            n,
            &[
                "{stand} still",
                "{stand} in place",
                "{stay} standing",
                "{remain} upright",
            ],
            p,
        )
        .into(),
        Base::Locomote {
            gait,
            direction,
            pace,
            turn,
            circle,
        } => {
            let sideways = matches!(direction, Direction::Left | Direction::Right);
            let verb = match (gait, sideways) {
                (Gait::Walk, true) => {
                    choose(n, &["{step}", "{walk}", "{shuffle}", "{sidestep}"], p)
                }
                (Gait::Walk, false) => choose(n, &["{walk}", "{walk}", "{stroll}", "{march}"], p),
                (Gait::Jog, _) => choose(n, &["{jog}", "{jog}", "{trot}"], p),
                (Gait::Run, _) => choose(n, &["{run}", "{run}", "{dash}"], p),
            };
            let dir = match direction {
                Direction::Forward => {
                    choose(n, &["forward", "ahead", "forwards", "straight ahead"], p)
                }
                Direction::Backward => choose(n, &["backward", "backwards", "in reverse"], p),
                Direction::Left => choose(
                    n,
                    &[
                        "sideways to the left",
                        "to the left side",
                        "leftward, sideways",
                    ],
                    p,
                ),
                Direction::Right => choose(
                    n,
                    &[
                        "sideways to the right",
                        "to the right side",
                        "rightward, sideways",
                    ],
                    p,
                ),
            };
            let pace = match pace {
                Pace::Slow => choose(
                    n,
                    &[" slowly", " at a slow pace", " leisurely", " unhurriedly"],
                    p,
                ),
                Pace::Normal => choose(n, &["", " at a steady pace", "", " at a normal pace"], p),
                Pace::Fast => choose(n, &[" quickly", " fast", " briskly", " at a rapid pace"], p),
            };
            let turn = match (turn, circle) {
                (None, _) => String::new(),
                (Some(s), false) => {
                    let w = side_word(s);
                    match choose(n, &["while", "curving", "arc", "veer"], p) {
                        "while" => format!(" while turning {w}"),
                        "curving" => format!(" curving to the {w}"),
                        "arc" => format!(" in an arc to the {w}"),
                        _ => format!(" and {{veer}} gradually to the {w}"),
                    }
                }
                (Some(s), true) => {
                    let w = side_word(s);
                    let spin = if s == Side::Left {
                        "counterclockwise"
                    } else {
                        "clockwise"
                    };
                    match choose(n, &["circle", "round", "loop"], p) {
                        "circle" => format!(" in a circle to the {w}"),
                        "round" => format!(" around in a {spin} circle"),
                        _ => format!(" in a full loop toward the {w}"),
                    }
                }
            };
            format!("{verb} {dir}{pace}{turn}")
        }
        Base::TurnInPlace { side, degrees } => {
            let w = side_word(side);
            let t = if degrees < 135.0 {
                choose(
                    n,
                    &[
                        "{turn} to the {w}",
                        "{turn} {w} on the spot",
                        "{rotate} ninety degrees to the {w}",
                        "{pivot} a quarter turn to the {w}",
                    ],
                    p,
                )
            } else if degrees < 270.0 {
                choose(
                    n,
                    &[
                        "{turn} around to the {w}",
                        "{turn} half a circle to the {w}",
                        "{face} the opposite way by turning {w}",
                    ],
                    p,
                )
            } else {
                choose(
                    n,
                    &[
                        "{turn} a full circle to the {w}",
                        "{spin} all the way around to the {w}",
                        "{make} a complete turn in place toward the {w}",
                    ],
                    p,
                )
            };
            t.replace("{w}", w)
        }
        Base::Squat { repeats } => match repeats {
            1 => choose(
                n,
                &[
                    "{squat} down and {stand} back up",
                    "{do} a squat",
                    "{crouch} down and {rise} again",
                    "{bend} the knees into a deep squat",
                ],
                p,
            )
            .into(),
            2 => choose(
                n,
                &[
                    "{squat} twice",
                    "{do} two squats",
                    "{perform} a pair of squats",
                ],
                p,
            )
            .into(),
            _ => choose(
                n,
                &[
                    "{squat} three times",
                    "{do} three squats",
                    "{perform} three squats in a row",
                ],
                p,
            )
            .into(),
        },
        Base::Lunge { side } => choose(
            n,
            &[
                "{lunge} forward with the {w} leg",
                "{step} into a lunge with the {w} foot",
                "{take} a deep lunge on the {w} leg",
            ],
            p,
        )
        .replace("{w}", side_word(side)),
        Base::Bow => choose(
            n,
            &[
                "{bow}",
                "{bow} forward",
                "{take} a bow",
                "{bend} forward politely at the waist",
            ],
            p,
        )
        .into(),
        Base::Kick { side } => choose(
            n,
            &[
                "{kick} forward with the {w} leg",
                "{kick} with the {w} foot",
                "{do} a front kick with the {w} leg",
            ],
            p,
        )
        .replace("{w}", side_word(side)),
        Base::Lean { side } => choose(
            n,
            &[
                "{lean} to the {w}",
                "{tilt} the upper body to the {w}",
                "{bend} sideways to the {w}",
            ],
            p,
        )
        .replace("{w}", side_word(side)),
        Base::Twist => choose(
            n,
            &[
                "{twist} the torso from side to side",
                "{rotate} the upper body left and right",
                "{swivel} the waist back and forth",
            ],
            p,
        )
        .into(),
        Base::OneLeg { side } => {
            let (up, down) = (side_word(side), side_word(side.other()));
            choose(
                n,
                &[
                    "{stand} on the {down} leg",
                    "{lift} the {up} foot and {balance} on the {down} leg",
                    "{raise} the {up} knee",
                    "{balance} on one leg with the {up} foot off the ground",
                ],
                p,
            )
            .replace("{up}", up)
            .replace("{down}", down)
        }
        Base::Jump { forward: false } => choose(
            n,
            &[
                "{jump} in place",
                "{jump} up",
                "{hop} once on the spot",
                "{leap} straight up",
            ],
            p,
        )
        .into(),
        Base::Jump { forward: true } => choose(
            n,
            &["{jump} forward", "{leap} ahead", "{do} a forward jump"],
            p,
        )
        .into(),
    }
}

fn hands(side: Option<Side>, n: &mut Noise, p: Phrasing) -> String {
    match side {
        None => choose(n, &["both hands", "both arms", "the two hands"], p).into(),
        Some(s) => {
            let w = side_word(s);
            choose(
                n,
                &["the {w} hand", "the {w} arm", "one hand, the {w} one"],
                p,
            )
            .replace("{w}", w)
        }
    }
}

fn upper_template(u: &Upper, n: &mut Noise, p: Phrasing) -> String {
    match *u {
        Upper::Wave { side } => {
            let h = hands(side, n, p);
            choose(
                n,
                &[
                    "{wave} {h}",
                    "{wave} {h} in the air",
                    "{greet} someone by waving {h}",
                ],
                p,
            )
            .replace("{h}", &h)
        }
        Upper::Reach { side, up } => {
            let h = hands(side, n, p);
            if up {
                choose(
                    n,
                    &[
                        "{reach} up with {h}",
                        "{stretch} {h} overhead",
                        "{lift} {h} high above the head",
                    ],
                    p,
                )
                .replace("{h}", &h)
            } else {
                choose(
                    n,
                    &[
                        "{reach} forward with {h}",
                        "{stretch} {h} out in front",
                        "{extend} {h} straight ahead",
                    ],
                    p,
                )
                .replace("{h}", &h)
            }
        }
        Upper::Raise { side: None } => choose(
            n,
            &[
                "{spread} both arms out to the sides",
                "{raise} both arms sideways",
                "{hold} the arms out in a T",
            ],
            p,
        )
        .into(),
        Upper::Raise { side: Some(s) } => choose(
            n,
            &[
                "{raise} the {w} arm out to the side",
                "{lift} the {w} arm sideways to shoulder height",
                "{hold} the {w} arm out horizontally",
            ],
            p,
        )
        .replace("{w}", side_word(s)),
        Upper::Punch => choose(
            n,
            &[
                "{punch} forward with alternating fists",
                "{throw} punches",
                "{box} the air",
                "{jab} with both fists",
            ],
            p,
        )
        .into(),
        Upper::Clap => choose(
            n,
            &[
                "{clap} the hands",
                "{clap} in front of the chest",
                "{applaud}",
            ],
            p,
        )
        .into(),
        Upper::Point { side } => choose(
            n,
            &[
                "{point} forward with the {w} hand",
                "{point} ahead using the {w} arm",
                "{indicate} something in front with the {w} hand",
            ],
            p,
        )
        .replace("{w}", side_word(side)),
        Upper::ArmCircles => choose(
            n,
            &[
                "{make} circles with both arms",
                "{circle} the arms",
                "{rotate} both arms in circles",
            ],
            p,
        )
        .into(),
    }
}

/// A segment as a verb phrase template (overlays joined to the base).
fn segment_phrase(s: &Segment, n: &mut Noise, p: Phrasing, form: Form) -> String {
    let base = base_template(&s.base, n, p);
    // Standing still under an arm action is the arm action alone.
    let Some(u) = &s.overlay else {
        return render(&base, form);
    };
    let arm = upper_template(u, n, p);
    if s.base == Base::Stand {
        return render(&arm, form);
    }
    match choose(n, &["while", "comma", "simultaneously"], p) {
        "while" => format!(
            "{} while {}",
            render(&base, form),
            render(&arm, Form::Gerund)
        ),
        "comma" => format!("{}, {}", render(&base, form), render(&arm, Form::Gerund)),
        _ => format!(
            "{} and {} at the same time",
            render(&base, form),
            render(&arm, form)
        ),
    }
}

pub(crate) fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().collect::<String>() + c.as_str(),
        None => String::new(),
    }
}

/// One caption of a program.
pub fn caption(program: &Program, n: &mut Noise, p: Phrasing) -> String {
    let subject = choose(
        n,
        &[
            "A person",
            "The robot",
            "Someone",
            "A humanoid robot",
            "",
            "",
            "The humanoid",
        ],
        p,
    );
    let form = if subject.is_empty() {
        Form::Base
    } else {
        Form::Third
    };
    let phrases: Vec<String> = program
        .segments
        .iter()
        .map(|s| segment_phrase(s, n, p, form))
        .collect();
    let mut body = phrases[0].clone();
    for (k, next) in phrases.iter().enumerate().skip(1) {
        let last = k + 1 == phrases.len();
        let joint = choose(
            n,
            &[
                ", then ",
                " and then ",
                ", after that ",
                ", and afterwards ",
            ],
            p,
        );
        if last || joint != ", after that " {
            body.push_str(joint);
        } else {
            body.push_str(", then ");
        }
        body.push_str(next);
    }
    let sentence = if subject.is_empty() {
        body
    } else {
        format!("{subject} {body}")
    };
    format!("{}.", capitalise(&sentence))
}

/// `count` distinct captions of a program (fewer if its phrasings run out).
pub fn captions(program: &Program, n: &mut Noise, p: Phrasing, count: usize) -> Vec<String> {
    let mut out: Vec<String> = Vec::with_capacity(count);
    for _ in 0..count * 4 {
        let c = caption(program, n, p);
        if !out.contains(&c) {
            out.push(c);
        }
        if out.len() == count {
            break;
        }
    }
    out
}
