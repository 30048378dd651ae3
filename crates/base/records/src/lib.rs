//! The records a run writes and reads back, as types.
//!
//! Every process of a run leaves what it did in its run folder, and later readers (a resumed
//! process, `gentrack report`, `bench loop`, `train compare`) read it back. Each file has one
//! record type here:
//!
//! | file | writer | record |
//! | --- | --- | --- |
//! | `<checkpoint>.metrics.jsonl` | `train tracker` | [`TrackerIteration`] per PPO iteration |
//! | `tracker.metrics.jsonl` | tracker-learner | [`LearnerIteration`] per update |
//! | `generator.metrics.jsonl` | generator-learner | [`GeneratorRound`] per loop round |
//! | `rounds.jsonl` | coordinator | [`RoundRecord`] per loop round |
//! | `summary.json` | coordinator | [`RunSummary`] |
//! | `final/final.json` | coordinator | [`FinalRecord`] |
//! | `<checkpoint>.metrics.jsonl` | `train tmr`, `train generator` | [`LossRecord`] per stretch of steps |
//!
//! Reading is strict ([`read_lines`], [`read_json`]): a missing field, a field of the wrong type
//! and a field the type does not know are each an error naming the file, the line and the
//! field, so a renamed key fails where it is read instead of emptying a report column. Fields
//! that older records lack are `Option`s. Writing is atomic ([`write_lines`], [`write_json`]):
//! a reader or a resumed process never sees half a file.

mod generator;
mod lines;
mod loss;
mod run;
mod tracker;

pub use generator::{DpoStats, GeneratorRound, GeneratorValidation, GrpoStats, SftStats};
pub use lines::{
    RecordError, parse, read_json, read_lines, read_lines_if_present, write_json, write_lines,
};
pub use loss::{LossRecord, TrainRate};
pub use run::{
    EvaluationRecord, FINAL_RECORD, FinalCheckpoint, FinalRecord, GENERATOR_ROUNDS, ROUNDS,
    RoundRecord, RunSummary, SUMMARY, StopReason, TRACKER_ITERATIONS,
};
pub use tracker::{DistillIteration, LearnerIteration, PpoIteration, TrackerIteration};

#[cfg(test)]
mod tests;
