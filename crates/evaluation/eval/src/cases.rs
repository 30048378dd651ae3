//! The references of splits, loaded and checked against their manifests' hashes.

use gentrack_corpus::Corpus;
use gentrack_extpolicy::{DANCE_MEMBER, ExternalPolicy, PACKAGE, sim2sim};
use gentrack_library::Library;
use gentrack_motion::Clip;
use gentrack_robot::Kinematics;
use gentrack_splits::Split;

use crate::EvalError;

/// The `dance` split's entry: holosoma-inference's baked dance.
pub const DANCE_ID: &str = "holosoma-inference/dance";

/// One reference to evaluate.
#[derive(Debug, Clone)]
pub struct Case {
    pub split: String,
    pub id: String,
    pub clip: Clip,
}

/// Every entry of `splits`: library clips from `library` (their manifest hashes checked), the
/// external dance from `policy` (loaded on demand when a split names it), and corpus motions from
/// `corpus` (needed only when a split names some: the Wild split).
pub fn load_cases(
    splits: &[&Split],
    library: &Library,
    policy: &mut Option<ExternalPolicy>,
    corpus: Option<&Corpus>,
    kin: &Kinematics,
) -> Result<Vec<Case>, EvalError> {
    let mut cases = Vec::new();
    for split in splits {
        if !split.clips.is_empty() {
            split.verify(library)?;
        }
        for c in &split.clips {
            cases.push(Case {
                split: split.name.clone(),
                id: c.id.clone(),
                clip: library.load(&c.id)?,
            });
        }
        for (k, e) in split.externals.iter().enumerate() {
            let field = |field: &str, reason: String| gentrack_splits::SplitError::Field {
                path: split.path.clone(),
                field: format!("external[{k}].{field}"),
                reason,
            };
            if e.id != DANCE_ID || e.package != PACKAGE || e.member != DANCE_MEMBER {
                return Err(field(
                    "id",
                    format!(
                        "`{}` is not a reference this build can load (only {DANCE_ID})",
                        e.id
                    ),
                )
                .into());
            }
            if policy.is_none() {
                *policy = Some(ExternalPolicy::load_dance()?);
            }
            let p = policy.as_ref().expect("loaded above");
            let clip = sim2sim::reference_clip(kin, &p.reference);
            let hash = gentrack_library::content_hash(&clip);
            if hash != e.hash || clip.frames() != e.frames {
                return Err(field(
                    "hash",
                    format!(
                        "the policy's baked reference hashes to {hash} ({} frames), the manifest says {} ({} frames)",
                        clip.frames(),
                        e.hash,
                        e.frames
                    ),
                )
                .into());
            }
            cases.push(Case {
                split: split.name.clone(),
                id: e.id.clone(),
                clip,
            });
        }
        for (k, c) in split.corpus.iter().enumerate() {
            let field = |field: &str, reason: String| gentrack_splits::SplitError::Field {
                path: split.path.clone(),
                field: format!("corpus[{k}].{field}"),
                reason,
            };
            let Some(corpus) = corpus else {
                return Err(field(
                    "id",
                    "a corpus motion, and no corpus is loaded (run `gentrack corpus build`)".into(),
                )
                .into());
            };
            let item = corpus.get(&c.id).ok_or_else(|| {
                field(
                    "id",
                    format!(
                        "`{}` is not in the corpus (built with other settings?)",
                        c.id
                    ),
                )
            })?;
            let clip = corpus.clip(item).map_err(Box::new)?;
            let hash = gentrack_library::content_hash(&clip);
            if hash != c.hash || clip.frames() != c.frames {
                return Err(field(
                    "hash",
                    format!(
                        "the corpus's `{}` hashes to {hash} ({} frames), the manifest says {} ({} frames)",
                        c.id,
                        clip.frames(),
                        c.hash,
                        c.frames
                    ),
                )
                .into());
            }
            cases.push(Case {
                split: split.name.clone(),
                id: c.id.clone(),
                clip,
            });
        }
    }
    Ok(cases)
}
