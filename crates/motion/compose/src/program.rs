//! What a composed motion is made of: a [`Program`] of [`Segment`]s played in sequence, each a
//! [`Base`] action of the whole body with an optional upper-body [`Upper`] action overlaid, and the
//! seeded sampler that draws programs. A program holds every number its motion depends on, so a
//! motion is a pure function of its program, and a program of its seed.

use serde::{Deserialize, Serialize};

use gentrack_rng::Noise;

pub use crate::ik::Side;

/// How fast the legs move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Gait {
    Walk,
    Jog,
    Run,
}

/// Travel direction relative to where the pelvis faces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Direction {
    Forward,
    Backward,
    Left,
    Right,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Pace {
    Slow,
    Normal,
    Fast,
}

/// The whole-body action of a segment: it owns the legs and the pelvis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Base {
    Stand,
    /// `turn`: curving to that side while travelling; `circle`: far enough to come round.
    Locomote {
        gait: Gait,
        direction: Direction,
        pace: Pace,
        turn: Option<Side>,
        circle: bool,
    },
    TurnInPlace {
        side: Side,
        degrees: f64,
    },
    Squat {
        repeats: u32,
    },
    Lunge {
        side: Side,
    },
    Bow,
    Kick {
        side: Side,
    },
    Lean {
        side: Side,
    },
    Twist,
    OneLeg {
        side: Side,
    },
    Jump {
        forward: bool,
    },
}

/// An action of the arms, laid over a base that leaves them free. `None` as a side means both arms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Upper {
    Wave { side: Option<Side> },
    Reach { side: Option<Side>, up: bool },
    Raise { side: Option<Side> },
    Punch,
    Clap,
    Point { side: Side },
    ArmCircles,
}

/// One stretch of a program.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub base: Base,
    pub overlay: Option<Upper>,
    pub duration_s: f64,
    /// Scales amplitudes (depth, lift, reach), drawn in [0.85, 1.15].
    pub amount: f64,
    /// Scales rates (speed, cadence, oscillation), drawn in [0.85, 1.15].
    pub rate: f64,
}

/// A composed motion: segments back to back, each starting and ending in a neutral stance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Program {
    pub segments: Vec<Segment>,
}

impl Base {
    /// Whether the arms are free for an overlay.
    pub fn frees_arms(&self) -> bool {
        matches!(
            self,
            Base::Stand | Base::Locomote { .. } | Base::TurnInPlace { .. } | Base::OneLeg { .. }
        ) && !matches!(
            self,
            Base::Locomote {
                gait: Gait::Run,
                ..
            }
        )
    }

    /// A short label of the action, without phrasing: the unit that corpus statistics count and
    /// held-out compositions are made of.
    pub fn label(&self) -> String {
        match *self {
            Base::Stand => "stand".into(),
            Base::Locomote {
                gait,
                direction,
                pace,
                turn,
                circle,
            } => {
                let g = match gait {
                    Gait::Walk => "walk",
                    Gait::Jog => "jog",
                    Gait::Run => "run",
                };
                let d = match direction {
                    Direction::Forward => "forward",
                    Direction::Backward => "backward",
                    Direction::Left => "sideways left",
                    Direction::Right => "sideways right",
                };
                let p = match pace {
                    Pace::Slow => " slow",
                    Pace::Normal => "",
                    Pace::Fast => " fast",
                };
                let t = match (turn, circle) {
                    (None, _) => String::new(),
                    (Some(s), false) => format!(" turning {}", s.word()),
                    (Some(s), true) => format!(" circle {}", s.word()),
                };
                format!("{g} {d}{p}{t}")
            }
            Base::TurnInPlace { side, degrees } => {
                format!("turn {} {}", side.word(), degrees.round() as i64)
            }
            Base::Squat { .. } => "squat".into(),
            Base::Lunge { side } => format!("lunge {}", side.word()),
            Base::Bow => "bow".into(),
            Base::Kick { side } => format!("kick {}", side.word()),
            Base::Lean { side } => format!("lean {}", side.word()),
            Base::Twist => "twist".into(),
            Base::OneLeg { side } => format!("stand on {} leg", side.word()),
            Base::Jump { forward } => if forward { "jump forward" } else { "jump" }.into(),
        }
    }
}

fn sides(side: Option<Side>) -> &'static str {
    match side {
        None => "both",
        Some(Side::Left) => "left",
        Some(Side::Right) => "right",
    }
}

impl Upper {
    pub fn label(&self) -> String {
        match *self {
            Upper::Wave { side } => format!("wave {}", sides(side)),
            Upper::Reach { side, up } => {
                format!(
                    "reach {} {}",
                    if up { "up" } else { "forward" },
                    sides(side)
                )
            }
            Upper::Raise { side } => format!("raise {}", sides(side)),
            Upper::Punch => "punch".into(),
            Upper::Clap => "clap".into(),
            Upper::Point { side } => format!("point {}", side.word()),
            Upper::ArmCircles => "arm circles".into(),
        }
    }
}

impl Segment {
    /// `base` or `base + overlay`.
    pub fn label(&self) -> String {
        match &self.overlay {
            None => self.base.label(),
            Some(u) => format!("{} + {}", self.base.label(), u.label()),
        }
    }
}

impl Program {
    /// The composition: segment labels in order, `|`-separated. Held-out splits hold out whole
    /// compositions by this key.
    pub fn key(&self) -> String {
        self.segments
            .iter()
            .map(Segment::label)
            .collect::<Vec<_>>()
            .join(" | ")
    }

    /// Every action label the program uses (bases and overlays).
    pub fn actions(&self) -> Vec<String> {
        let mut out = Vec::new();
        for s in &self.segments {
            out.push(s.base.label());
            if let Some(u) = &s.overlay {
                out.push(u.label());
            }
        }
        out
    }

    pub fn duration_s(&self) -> f64 {
        self.segments.iter().map(|s| s.duration_s).sum()
    }
}

/// Longest composed motion (s): the generator's training window.
pub const MAX_PROGRAM_S: f64 = 10.0;

fn side(n: &mut Noise) -> Side {
    if n.chance(0.5) {
        Side::Left
    } else {
        Side::Right
    }
}

fn maybe_side(n: &mut Noise) -> Option<Side> {
    match n.below(3) {
        0 => None,
        1 => Some(Side::Left),
        _ => Some(Side::Right),
    }
}

/// A random base action with its duration range (s).
fn draw_base(n: &mut Noise) -> (Base, f64, f64) {
    match n.below(20) {
        0..=8 => {
            let gait = *n.pick(&[Gait::Walk, Gait::Walk, Gait::Walk, Gait::Jog, Gait::Run]);
            let direction = if gait == Gait::Walk {
                *n.pick(&[
                    Direction::Forward,
                    Direction::Forward,
                    Direction::Backward,
                    Direction::Left,
                    Direction::Right,
                ])
            } else {
                *n.pick(&[Direction::Forward, Direction::Forward, Direction::Backward])
            };
            let pace = *n.pick(&[Pace::Slow, Pace::Normal, Pace::Fast]);
            let forwardish = matches!(direction, Direction::Forward | Direction::Backward);
            let turn = (forwardish && n.chance(0.35)).then(|| side(n));
            let circle = turn.is_some() && gait == Gait::Walk && n.chance(0.4);
            let base = Base::Locomote {
                gait,
                direction,
                pace,
                turn,
                circle,
            };
            if circle {
                (base, 6.0, 8.0)
            } else {
                (base, 2.5, 5.0)
            }
        }
        9..=10 => {
            let degrees = *n.pick(&[90.0, 180.0, 360.0]);
            let (lo, hi) = if degrees > 200.0 {
                (3.5, 5.0)
            } else {
                (2.0, 3.5)
            };
            (
                Base::TurnInPlace {
                    side: side(n),
                    degrees,
                },
                lo,
                hi,
            )
        }
        11 => (Base::Stand, 2.0, 4.0),
        12 => (
            Base::Squat {
                repeats: 1 + n.below(3) as u32,
            },
            2.5,
            4.5,
        ),
        13 => (Base::Lunge { side: side(n) }, 2.5, 3.5),
        14 => (Base::Bow, 2.0, 3.5),
        15 => (Base::Kick { side: side(n) }, 1.8, 2.8),
        16 => (Base::Lean { side: side(n) }, 2.0, 3.5),
        17 => (Base::Twist, 2.5, 4.0),
        18 => (Base::OneLeg { side: side(n) }, 2.5, 4.0),
        _ => (
            Base::Jump {
                forward: n.chance(0.5),
            },
            1.6,
            2.2,
        ),
    }
}

fn draw_upper(n: &mut Noise) -> Upper {
    match n.below(7) {
        0 => Upper::Wave {
            side: maybe_side(n),
        },
        1 => Upper::Reach {
            side: maybe_side(n),
            up: n.chance(0.5),
        },
        2 => Upper::Raise {
            side: maybe_side(n),
        },
        3 => Upper::Punch,
        4 => Upper::Clap,
        5 => Upper::Point { side: side(n) },
        _ => Upper::ArmCircles,
    }
}

/// Draws a program: one to three segments within [`MAX_PROGRAM_S`], a third of the free-armed
/// bases with an overlay, and a few upper-body actions on their own (over standing).
pub fn draw_program(n: &mut Noise) -> Program {
    let count = *n.pick(&[1usize, 1, 2, 2, 2, 3]);
    let mut segments: Vec<Segment> = Vec::new();
    let mut total = 0.0;
    for _ in 0..count {
        let (mut base, mut lo, mut hi) = draw_base(n);
        if n.chance(0.15) {
            (base, lo, hi) = (Base::Stand, 2.5, 4.0);
        }
        let duration = (n.range(lo, hi) * 30.0).round() / 30.0;
        if total + duration > MAX_PROGRAM_S {
            break;
        }
        // Standing still is always dressed with an arm action; other free-armed bases sometimes.
        let overlay =
            (base == Base::Stand || (base.frees_arms() && n.chance(0.35))).then(|| draw_upper(n));
        total += duration;
        segments.push(Segment {
            base,
            overlay,
            duration_s: duration,
            amount: n.range(0.85, 1.15),
            rate: n.range(0.85, 1.15),
        });
    }
    if segments.is_empty() {
        segments.push(Segment {
            base: Base::Stand,
            overlay: Some(draw_upper(n)),
            duration_s: 3.0,
            amount: 1.0,
            rate: 1.0,
        });
    }
    Program { segments }
}
