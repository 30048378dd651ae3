//! Frozen splits: committed manifests (`assets/splits/*.toml`) that name the clips of the tracker's
//! training pool and of the held-out evaluation splits, each with the content hash the library must
//! still hold for it.
//!
//! A manifest has a `name`, a `role` (`train` or `test`) and entries: `[[clip]]` for library clips
//! (`id`, `recording`, `hash`) and `[[external]]` for references that live outside the library (the
//! external policy's baked dance: `id`, `package`, `member`, `frames`, `hash`) and `[[corpus]]` for
//! motions of the generator's corpus, which `gentrack corpus build` regenerates from its seed (`id`,
//! `frames`, `hash`: the Wild split of held-out compositions). The rules, checked by
//! [`SplitSet::check`]: names are unique, no clip or recording appears in a train split and a test
//! split, and [`SplitSet::training_pool`] refuses anything that is, or overlaps, a test split: no test
//! item enters training or checkpoint selection.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use gentrack_library::Library;
use serde::Deserialize;

#[derive(Debug, thiserror::Error)]
pub enum SplitError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Parse { path: PathBuf, reason: String },
    #[error("{path}: {field}: {reason}")]
    Field {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error("{what} `{id}` is in train split `{train}` and test split `{test}`")]
    Leak {
        what: &'static str,
        id: String,
        train: String,
        test: String,
    },
    #[error("split `{0}` appears twice")]
    Duplicate(String),
    #[error("no split named `{0}`")]
    Unknown(String),
    #[error("split `{0}` is a test split: test clips never enter training")]
    TestPool(String),
    #[error(transparent)]
    Library(#[from] gentrack_library::LibraryError),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Train,
    Test,
}

/// A library clip of a split.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ClipRef {
    pub id: String,
    pub recording: String,
    /// The library's content hash (SHA-256 hex) of the clip.
    pub hash: String,
    /// Relative sampling weight in a training pool (default 1): a clip's episode starts are
    /// drawn in proportion to its weight times its length. Unused by test splits.
    #[serde(default = "unit_weight", skip_serializing_if = "is_unit_weight")]
    pub weight: f64,
}

fn unit_weight() -> f64 {
    1.0
}

fn is_unit_weight(w: &f64) -> bool {
    *w == 1.0
}

/// A reference outside the library (a registry package member).
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ExternalRef {
    pub id: String,
    /// Registry package name (assets/registry.toml).
    pub package: String,
    pub member: String,
    pub frames: usize,
    /// Content hash of the reference as a library clip would be hashed.
    pub hash: String,
}

/// A motion of the generator's corpus (`gentrack corpus build`), by item id.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct CorpusRef {
    pub id: String,
    pub frames: usize,
    /// Content hash of the decoded motion as a library clip would be hashed.
    pub hash: String,
    /// The motion's composition (what the corpus holds out whole); absent in older manifests.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub composition: Option<String>,
    /// Relative sampling weight in a training pool, as [`ClipRef::weight`].
    #[serde(default = "unit_weight", skip_serializing_if = "is_unit_weight")]
    pub weight: f64,
}

/// One manifest.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Split {
    pub name: String,
    pub role: Role,
    #[serde(default, rename = "clip", skip_serializing_if = "Vec::is_empty")]
    pub clips: Vec<ClipRef>,
    #[serde(default, rename = "external", skip_serializing_if = "Vec::is_empty")]
    pub externals: Vec<ExternalRef>,
    #[serde(default, rename = "corpus", skip_serializing_if = "Vec::is_empty")]
    pub corpus: Vec<CorpusRef>,
    #[serde(skip)]
    pub path: PathBuf,
}

impl Split {
    /// The ids of every reference the split names: library clips, external references and
    /// corpus motions.
    pub fn reference_ids(&self) -> impl Iterator<Item = &str> {
        let clips = self.clips.iter().map(|c| c.id.as_str());
        let externals = self.externals.iter().map(|e| e.id.as_str());
        clips
            .chain(externals)
            .chain(self.corpus.iter().map(|c| c.id.as_str()))
    }

    pub fn load(path: &Path) -> Result<Split, SplitError> {
        let text = std::fs::read_to_string(path).map_err(|source| SplitError::Io {
            path: path.to_owned(),
            source,
        })?;
        let mut split: Split = toml::from_str(&text).map_err(|e| SplitError::Parse {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        split.path = path.to_owned();
        let field = |field: String, reason: &str| SplitError::Field {
            path: path.to_owned(),
            field,
            reason: reason.to_owned(),
        };
        if split.name.trim().is_empty() {
            return Err(field("name".into(), "must not be empty"));
        }
        if split.clips.is_empty() && split.externals.is_empty() && split.corpus.is_empty() {
            return Err(field("clip".into(), "a split needs at least one entry"));
        }
        // A training pool may hold corpus motions as references only (their captions never
        // reach the tracker), and only with the composition they are held out by, so that
        // [`SplitSet::check`] can refuse one a test split holds.
        for (k, c) in split.corpus.iter().enumerate() {
            if split.role == Role::Train && c.composition.is_none() {
                return Err(field(
                    format!("corpus[{k}].composition"),
                    "a training pool's corpus motion must name its composition",
                ));
            }
        }
        let weights = (split.clips.iter().enumerate())
            .map(|(k, c)| (format!("clip[{k}].weight"), c.weight))
            .chain(
                (split.corpus.iter().enumerate())
                    .map(|(k, c)| (format!("corpus[{k}].weight"), c.weight)),
            );
        for (at, w) in weights {
            if !(w.is_finite() && w > 0.0) {
                return Err(field(at, "must be a positive number"));
            }
        }
        let mut seen = BTreeSet::new();
        let entries = (split.clips.iter().enumerate())
            .map(|(k, c)| (format!("clip[{k}]"), &c.id, &c.hash))
            .chain(
                (split.externals.iter().enumerate())
                    .map(|(k, e)| (format!("external[{k}]"), &e.id, &e.hash)),
            )
            .chain(
                (split.corpus.iter().enumerate())
                    .map(|(k, c)| (format!("corpus[{k}]"), &c.id, &c.hash)),
            );
        for (at, id, hash) in entries {
            if !seen.insert(id.as_str()) {
                return Err(field(format!("{at}.id"), "appears twice"));
            }
            if hash.len() != 64 || !hash.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(field(
                    format!("{at}.hash"),
                    "must be 64 hex digits (SHA-256)",
                ));
            }
        }
        Ok(split)
    }

    /// The manifest as committed: `header` as comment lines, then the TOML.
    pub fn to_manifest(&self, header: &str) -> String {
        let mut text: String = header.lines().map(|l| format!("# {l}\n")).collect();
        text += &toml::to_string(self).expect("a split serialises");
        text
    }

    /// Every entry's id.
    pub fn ids(&self) -> impl Iterator<Item = &str> {
        self.clips
            .iter()
            .map(|c| c.id.as_str())
            .chain(self.externals.iter().map(|e| e.id.as_str()))
            .chain(self.corpus.iter().map(|c| c.id.as_str()))
    }

    /// Checks every clip against `library`: present, same hash, same recording.
    pub fn verify(&self, library: &Library) -> Result<(), SplitError> {
        for (k, c) in self.clips.iter().enumerate() {
            let entry = library.get(&c.id).map_err(|e| SplitError::Field {
                path: self.path.clone(),
                field: format!("clip[{k}].id"),
                reason: e.to_string(),
            })?;
            let mismatch = |field: &str, want: &str, got: &str| SplitError::Field {
                path: self.path.clone(),
                field: format!("clip[{k}].{field}"),
                reason: format!(
                    "`{}`: the manifest says {want}, the library holds {got}",
                    c.id
                ),
            };
            if entry.hash != c.hash {
                return Err(mismatch("hash", &c.hash, &entry.hash));
            }
            if entry.recording != c.recording {
                return Err(mismatch("recording", &c.recording, &entry.recording));
            }
        }
        Ok(())
    }
}

/// Every split of a folder of manifests.
#[derive(Debug, Clone)]
pub struct SplitSet {
    pub splits: Vec<Split>,
}

impl SplitSet {
    /// The project's committed splits (`assets/splits`).
    pub fn committed() -> Result<SplitSet, SplitError> {
        let root = gentrack_assets::project_root().map_err(|e| SplitError::Parse {
            path: PathBuf::from("assets/splits"),
            reason: e.to_string(),
        })?;
        SplitSet::load_dir(&root.join("assets").join("splits"))
    }

    /// Every `*.toml` in `dir`, checked ([`SplitSet::check`]).
    pub fn load_dir(dir: &Path) -> Result<SplitSet, SplitError> {
        let io = |source| SplitError::Io {
            path: dir.to_owned(),
            source,
        };
        let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(io)?
            .map(|e| e.map(|e| e.path()))
            .collect::<Result<_, _>>()
            .map_err(io)?;
        paths.retain(|p| p.extension().is_some_and(|e| e == "toml"));
        paths.sort();
        let splits = paths
            .iter()
            .map(|p| Split::load(p))
            .collect::<Result<_, _>>()?;
        let set = SplitSet { splits };
        set.check()?;
        Ok(set)
    }

    /// Unique names; no clip id, recording or corpus composition in both a train and a test
    /// split.
    pub fn check(&self) -> Result<(), SplitError> {
        let mut names = BTreeSet::new();
        for s in &self.splits {
            if !names.insert(s.name.as_str()) {
                return Err(SplitError::Duplicate(s.name.clone()));
            }
        }
        let mut test_ids = BTreeMap::new();
        let mut test_recordings = BTreeMap::new();
        let mut test_compositions = BTreeMap::new();
        for s in self.splits.iter().filter(|s| s.role == Role::Test) {
            for id in s.ids() {
                test_ids.insert(id, s.name.as_str());
            }
            for c in &s.clips {
                test_recordings.insert(c.recording.as_str(), s.name.as_str());
            }
            for c in &s.corpus {
                if let Some(k) = &c.composition {
                    test_compositions.insert(k.as_str(), s.name.as_str());
                }
            }
        }
        for s in self.splits.iter().filter(|s| s.role == Role::Train) {
            for id in s.ids() {
                if let Some(test) = test_ids.get(id) {
                    return Err(SplitError::Leak {
                        what: "clip",
                        id: id.to_owned(),
                        train: s.name.clone(),
                        test: (*test).to_owned(),
                    });
                }
            }
            for c in &s.clips {
                if let Some(test) = test_recordings.get(c.recording.as_str()) {
                    return Err(SplitError::Leak {
                        what: "recording",
                        id: c.recording.clone(),
                        train: s.name.clone(),
                        test: (*test).to_owned(),
                    });
                }
            }
            for k in s.corpus.iter().filter_map(|c| c.composition.as_deref()) {
                if let Some(test) = test_compositions.get(k) {
                    return Err(SplitError::Leak {
                        what: "composition",
                        id: k.to_owned(),
                        train: s.name.clone(),
                        test: (*test).to_owned(),
                    });
                }
            }
        }
        Ok(())
    }

    pub fn get(&self, name: &str) -> Result<&Split, SplitError> {
        self.splits
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| SplitError::Unknown(name.to_owned()))
    }

    /// The split a trainer may draw from: a train split (so, by [`SplitSet::check`], sharing no
    /// clip or recording with any test split).
    pub fn training_pool(&self, name: &str) -> Result<&Split, SplitError> {
        let split = self.get(name)?;
        if split.role != Role::Train {
            return Err(SplitError::TestPool(name.to_owned()));
        }
        Ok(split)
    }

    pub fn test_splits(&self) -> impl Iterator<Item = &Split> {
        self.splits.iter().filter(|s| s.role == Role::Test)
    }
}

#[cfg(test)]
mod tests;
