//! The committed captions of the registry clips (`assets/captions/registry.toml`), checked on load:
//! a bad window is refused with the file, the field and the reason.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::CorpusError;

/// Longest captioned window (s): the generator's training length.
pub const MAX_WINDOW_S: f64 = 10.0;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Window {
    pub start_s: f64,
    pub end_s: f64,
    /// Who wrote the captions: `hand` for every window of this file.
    pub written: String,
    pub actions: Vec<String>,
    pub captions: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptionedClip {
    pub id: String,
    /// What was measured on the clip before it was captioned.
    pub note: String,
    #[serde(rename = "window")]
    pub windows: Vec<Window>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegistryCaptions {
    #[serde(rename = "clip")]
    pub clips: Vec<CaptionedClip>,
}

impl RegistryCaptions {
    /// The project's committed file.
    pub fn committed() -> Result<RegistryCaptions, CorpusError> {
        let root = gentrack_assets::project_root().map_err(|e| CorpusError::Field {
            path: PathBuf::from("assets/captions/registry.toml"),
            field: "file".into(),
            reason: e.to_string(),
        })?;
        RegistryCaptions::load(&root.join("assets/captions/registry.toml"))
    }

    pub fn load(path: &Path) -> Result<RegistryCaptions, CorpusError> {
        let text = std::fs::read_to_string(path).map_err(|source| CorpusError::Io {
            path: path.to_owned(),
            source,
        })?;
        let parsed: RegistryCaptions = toml::from_str(&text).map_err(|e| CorpusError::Field {
            path: path.to_owned(),
            field: "toml".into(),
            reason: e.to_string(),
        })?;
        parsed.check(path)?;
        Ok(parsed)
    }

    fn check(&self, path: &Path) -> Result<(), CorpusError> {
        let bad = |field: String, reason: String| CorpusError::Field {
            path: path.to_owned(),
            field,
            reason,
        };
        let mut seen = std::collections::HashSet::new();
        for c in &self.clips {
            if !seen.insert(c.id.as_str()) {
                return Err(bad(format!("clip `{}`", c.id), "captioned twice".into()));
            }
            if c.windows.is_empty() {
                return Err(bad(format!("clip `{}`.window", c.id), "no windows".into()));
            }
            for (k, w) in c.windows.iter().enumerate() {
                let field = |f: &str| format!("clip `{}`.window[{k}].{f}", c.id);
                if !(w.start_s >= 0.0 && w.end_s > w.start_s) {
                    return Err(bad(
                        field("end_s"),
                        format!("window {}..{} s is empty or negative", w.start_s, w.end_s),
                    ));
                }
                if w.end_s - w.start_s > MAX_WINDOW_S + 1e-9 {
                    return Err(bad(
                        field("end_s"),
                        format!(
                            "window of {:.1} s exceeds {MAX_WINDOW_S} s",
                            w.end_s - w.start_s
                        ),
                    ));
                }
                if w.written != "hand" {
                    return Err(bad(
                        field("written"),
                        format!(
                            "`{}`: this file holds hand-written captions only",
                            w.written
                        ),
                    ));
                }
                if w.captions.is_empty() || w.captions.iter().any(|s| s.trim().is_empty()) {
                    return Err(bad(
                        field("captions"),
                        "empty caption list or caption".into(),
                    ));
                }
                if w.actions.is_empty() {
                    return Err(bad(field("actions"), "no actions".into()));
                }
            }
        }
        Ok(())
    }
}
