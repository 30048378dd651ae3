//! The procedural G1 motion composer: thousands of captioned motions from a seed, for the
//! generator's corpus (the registries carry G1 motions but no text).
//!
//! - [`program`]: what a motion is made of — locomotion (walk, jog, run; forward, backward,
//!   sideways, turning, circles; slow to fast), turning in place, whole-body actions (squat, lunge,
//!   bow, kick, lean, twist, one-leg stand, jump) and arm actions (wave, reach, raise, punch, clap,
//!   point, arm circles) laid over a base that frees the arms; segments in sequence.
//! - [`render`]: a [`Program`] to a 30 FPS [`gentrack_motion::Clip`]; soles are planned (planted,
//!   or swinging between footholds) and the legs follow by inverse kinematics ([`ik`]), so planted
//!   feet do not skate. Joints stay inside their limits.
//! - [`caption`]: captions from varied phrasings, with a held-out set of phrasings for test prompts.
//! - [`widen`]: training captions rewritten as people type them (subjects, requests, connectors,
//!   digits, dropped articles), never in a held-out phrasing.
//! - [`reword`]: training captions in synonyms no caption uses, for validation prompts in wording
//!   the generator has not read.
//!
//! The motions are kinematically plausible, not dynamically feasible: nothing here balances the
//! robot. Closing that gap is what GenTrack's loop is for.
//!
//! ```no_run
//! use gentrack_compose::{Composer, caption, program};
//! let composer = Composer::new(gentrack_motion::g1_model().unwrap());
//! let mut noise = gentrack_rng::Noise::new(7);
//! let prog = program::draw_program(&mut noise);
//! let motion = composer.render(&prog).clip;
//! let text = caption::caption(&prog, &mut noise, caption::Phrasing::Train);
//! println!("{text}: {} frames", motion.frames());
//! ```

pub mod caption;
pub mod ik;
pub mod program;
pub mod render;
pub mod reword;
pub mod widen;

pub use program::{Base, Program, Segment, Upper};
pub use render::{Composer, Rendered};

#[cfg(test)]
mod tests;
