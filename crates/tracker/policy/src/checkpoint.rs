//! Self-describing checkpoints: the weights, the log-std and both normalisers as safetensors, with
//! metadata that says what the numbers mean (the layout, which a loader compares) and where they
//! came from (command, seed, budget, revision: free-form provenance).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use crate::{ActorCritic, NetConfig, PolicyError, Result};

/// Format tag every checkpoint carries.
pub const FORMAT: &str = "gentrack-policy-v1";

/// What the observation and action vectors are: entries the loader must find identical.
/// (For the tracker: joint names and order, gains, action scale, observation terms.)
pub type Layout = BTreeMap<String, String>;

/// A saved policy.
#[derive(Debug)]
pub struct Checkpoint {
    pub policy: ActorCritic,
    pub layout: Layout,
    /// Training command, seed, budget, git revision, iteration...
    pub provenance: BTreeMap<String, String>,
}

impl Checkpoint {
    /// Writes the checkpoint atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        save_policy(&self.policy, &self.layout, &self.provenance, path)
    }
}

/// Writes `policy` with its layout and provenance as a checkpoint at `path`, atomically.
pub fn save_policy(
    policy: &ActorCritic,
    layout: &Layout,
    provenance: &BTreeMap<String, String>,
    path: &Path,
) -> Result<()> {
    {
        let p = policy;
        let mut tensors: Vec<(String, Tensor)> = p
            .varmap()
            .data()
            .lock()
            .expect("varmap lock")
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        for (name, norm) in [
            ("actor_norm", &p.actor_norm),
            ("critic_norm", &p.critic_norm),
        ] {
            let f = |v: &[f64]| Tensor::from_vec(v.to_vec(), v.len(), &Device::Cpu);
            tensors.push((format!("{name}.mean"), f(&norm.mean)?));
            tensors.push((format!("{name}.var"), f(&norm.var)?));
            tensors.push((format!("{name}.count"), f(&[norm.count])?));
        }
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        let mut metadata = HashMap::new();
        metadata.insert("format".to_owned(), FORMAT.to_owned());
        metadata.insert(
            "net".to_owned(),
            serde_json::to_string(&p.config).expect("config serialises"),
        );
        metadata.insert(
            "layout".to_owned(),
            serde_json::to_string(layout).expect("layout serialises"),
        );
        metadata.insert(
            "provenance".to_owned(),
            serde_json::to_string(provenance).expect("provenance serialises"),
        );
        let bytes =
            safetensors::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(metadata))
                .map_err(|e| PolicyError::Checkpoint {
                    path: path.display().to_string(),
                    reason: e.to_string(),
                })?;
        gentrack_atomic::write_bytes(path, &bytes).map_err(|source| PolicyError::Io {
            path: path.display().to_string(),
            source,
        })
    }
}

/// The first difference between a checkpoint's layout and what a loader expects, if any.
fn layout_difference(layout: &Layout, expected: &Layout) -> Option<String> {
    for (k, want) in expected {
        match layout.get(k) {
            None => return Some(format!("layout `{k}` missing (made for another layout)")),
            Some(got) if got != want => {
                return Some(format!(
                    "layout `{k}` is `{got}`, this build expects `{want}`: a checkpoint for another layout"
                ));
            }
            Some(_) => {}
        }
    }
    layout
        .keys()
        .find(|k| !expected.contains_key(*k))
        .map(|k| format!("layout `{k}` unknown to this build: a checkpoint for another layout"))
}

impl Checkpoint {
    /// Reads a checkpoint and checks that it was made for `expected` (every key equal).
    pub fn load(path: &Path, expected: &Layout, device: &Device) -> Result<Checkpoint> {
        Ok(Self::load_any(path, std::slice::from_ref(expected), device)?.0)
    }

    /// Reads a checkpoint made for one of `candidates` (every key equal to that candidate's) and
    /// says which. A file for none of them is refused with its first difference from the
    /// candidate that shares the most entries.
    pub fn load_any(
        path: &Path,
        candidates: &[Layout],
        device: &Device,
    ) -> Result<(Checkpoint, usize)> {
        let shown = path.display().to_string();
        let bad = |reason: String| PolicyError::Checkpoint {
            path: shown.clone(),
            reason,
        };
        let bytes = std::fs::read(path).map_err(|source| PolicyError::Io {
            path: shown.clone(),
            source,
        })?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let meta = meta
            .metadata()
            .clone()
            .ok_or_else(|| bad("no metadata: not a GenTrack checkpoint".into()))?;
        let field = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| bad(format!("metadata `{k}` missing")))
        };
        let format = field("format")?;
        if format != FORMAT {
            return Err(bad(format!("format `{format}`, expected `{FORMAT}`")));
        }
        let config: NetConfig = serde_json::from_str(&field("net")?)
            .map_err(|e| bad(format!("metadata `net`: {e}")))?;
        let layout: Layout = serde_json::from_str(&field("layout")?)
            .map_err(|e| bad(format!("metadata `layout`: {e}")))?;
        let provenance = serde_json::from_str(&field("provenance")?)
            .map_err(|e| bad(format!("metadata `provenance`: {e}")))?;
        let chosen = match candidates
            .iter()
            .position(|c| layout_difference(&layout, c).is_none())
        {
            Some(i) => i,
            None => {
                let shared =
                    |c: &Layout| c.iter().filter(|(k, v)| layout.get(*k) == Some(v)).count();
                // Ties go to the earlier candidate.
                let closest = candidates
                    .iter()
                    .rev()
                    .max_by_key(|c| shared(c))
                    .ok_or_else(|| bad("no layout to load it for".into()))?;
                return Err(bad(layout_difference(&layout, closest).expect("differs")));
            }
        };
        let mut policy = ActorCritic::new(config, device, 0)?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, device)?;
        {
            let data = policy.varmap().data().lock().expect("varmap lock");
            for (name, var) in data.iter() {
                let t = tensors
                    .get(name)
                    .ok_or_else(|| bad(format!("tensor `{name}` missing")))?;
                if t.shape() != var.shape() {
                    return Err(bad(format!(
                        "tensor `{name}` has shape {:?}, the network needs {:?}",
                        t.shape(),
                        var.shape()
                    )));
                }
                var.set(&t.to_dtype(DType::F32)?)?;
            }
        }
        for (name, norm) in [
            ("actor_norm", &mut policy.actor_norm),
            ("critic_norm", &mut policy.critic_norm),
        ] {
            let get = |k: &str| -> Result<Vec<f64>> {
                let t = tensors
                    .get(&format!("{name}.{k}"))
                    .ok_or_else(|| bad(format!("tensor `{name}.{k}` missing")))?;
                Ok(t.to_dtype(DType::F64)?.to_vec1()?)
            };
            let (mean, var, count) = (get("mean")?, get("var")?, get("count")?);
            if mean.len() != norm.dim() || var.len() != norm.dim() || count.len() != 1 {
                return Err(bad(format!("normaliser `{name}` does not fit the network")));
            }
            norm.mean = mean;
            norm.var = var;
            norm.count = count[0];
        }
        Ok((
            Checkpoint {
                policy,
                layout,
                provenance,
            },
            chosen,
        ))
    }
}
