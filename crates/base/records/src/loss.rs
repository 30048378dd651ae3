//! The loss log of a corpus trainer (`train tmr`, `train generator`), one record per stretch of
//! optimiser steps, beside the checkpoint (`<checkpoint>.metrics.jsonl`).

use serde::{Deserialize, Serialize};

/// The mean loss over the optimiser steps since the previous record, ending at `step`, and how
/// fast they went.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossRecord {
    pub step: usize,
    pub loss: f64,
    #[serde(flatten)]
    pub rate: TrainRate,
}

/// What a trainer's rate counts: TMR-G1 trains on text-motion pairs, the generator on clips.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainRate {
    PairsPerS(f64),
    ClipsPerS(f64),
}
