//! What a run's folder holds across its processes: the last round boundary the coordinator
//! recorded (where a restarted set resumes and the learners roll back to), and where a finished
//! loop leaves its last tracker and generator.

use gentrack_proto::CheckpointKind;
use gentrack_records::RoundRecord;

use crate::{NodeError, SetConfig};

/// The run folder's checkpoint store (sealed tracker, generator, pool and scores versions).
pub const CHECKPOINTS: &str = "checkpoints";

/// Where a finished loop leaves its last tracker and generator (and `final.json`), for the
/// controls that start from them (final-G replay, a frozen strong judge).
pub const FINAL_DIR: &str = "final";

/// The last round boundary of a loop run: the round `rounds.jsonl` recorded last and the
/// tracker it exported (round 0's: the starting tracker). A set started again resumes here:
/// the coordinator runs the next round, the learners roll back to it ([`roll_back`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoundBoundary {
    pub round: u32,
    pub tracker_version: u64,
}

impl RoundBoundary {
    /// `None` before round 0 is recorded (or for a tracker-only set).
    pub fn read(config: &SetConfig) -> Result<Option<RoundBoundary>, NodeError> {
        if config.cotrain.is_none() {
            return Ok(None);
        }
        let rounds: Vec<RoundRecord> =
            gentrack_records::read_lines_if_present(&rounds_path(config))?;
        Ok(rounds.last().map(RoundBoundary::after))
    }

    /// The boundary after round `r`.
    pub fn after(r: &RoundRecord) -> RoundBoundary {
        RoundBoundary {
            round: r.round,
            tracker_version: r.export_tracker_version,
        }
    }
}

/// Removes the files of `kind` after version `keep` (every one with `None`), with their seals
/// and optimiser states: what a round that did not finish left behind. Returns the versions
/// removed.
pub fn roll_back(
    store: &gentrack_transport::CheckpointStore,
    kind: CheckpointKind,
    keep: Option<u64>,
) -> Result<Vec<u64>, NodeError> {
    let after: Vec<u64> = store
        .versions(kind)?
        .into_iter()
        .filter(|v| keep.is_none_or(|k| *v > k))
        .collect();
    for v in &after {
        let _ = std::fs::remove_file(gentrack_optim::state_path(&store.path(kind, *v)));
        store.remove(kind, *v);
    }
    Ok(after)
}

/// The rounds a run finished, one JSON line each (`rounds.jsonl`).
pub fn rounds_path(config: &SetConfig) -> std::path::PathBuf {
    config.set.run_dir.join(gentrack_records::ROUNDS)
}
