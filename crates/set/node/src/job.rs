//! An execution job's reference on the wire: the generated pool's rows, frame by frame, after the
//! job's header (the coordinator writes them, the actor reads them back).

use gentrack_motion::Clip;
use gentrack_proto::{JOB_FRAME, JobHeader};

use crate::{NodeError, SetConfig};

// A job carries a reference in the generated pool's row layout.
const _: () = assert!(gentrack_genpool::FRAME == JOB_FRAME);

/// A job's reference back as a clip.
pub fn job_clip(header: &JobHeader, payload: &[f32]) -> Result<Clip, NodeError> {
    let frames = header.frames as usize;
    if payload.len() != frames * JOB_FRAME || frames == 0 {
        return Err(NodeError::Job(format!(
            "job {}: {} numbers for {frames} frames of {JOB_FRAME}",
            header.job,
            payload.len()
        )));
    }
    Ok(gentrack_genpool::clip_of(payload, header.fps))
}

/// A clip as a job's payload rows.
pub fn clip_payload(clip: &Clip) -> Vec<f32> {
    gentrack_genpool::rows(clip)
}

/// The references of the set's frozen evaluations (`evaluation.split`), checked against the
/// manifest's hashes: library clips, and corpus motions from the loop's corpus.
pub fn evaluation_references(
    config: &SetConfig,
) -> Result<(gentrack_splits::Split, Vec<gentrack_eval::cases::Case>), NodeError> {
    let split = config
        .evaluation
        .load(&gentrack_splits::SplitSet::committed()?)?;
    let library = gentrack_library::Library::open(&config.library_dir()?)?;
    let corpus = crate::split_corpus(config, &split)?;
    let kin = gentrack_robot::Kinematics::new(&gentrack_robot::Model::load_g1()?);
    let cases =
        gentrack_eval::cases::load_cases(&[&split], &library, &mut None, corpus.as_ref(), &kin)?;
    Ok((split, cases))
}
