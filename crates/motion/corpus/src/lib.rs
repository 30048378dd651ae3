//! The generator's text-motion corpus, built reproducibly from committed text and a seed:
//!
//! - every structurally valid registry clip, cut into the hand-captioned windows of
//!   `assets/captions/registry.toml` ([`captions`]);
//! - procedural motions of the composer (`gentrack-compose`), each with several captions.
//!
//! Splits hold out whole compositions and phrasings, not random clips: a procedural motion is a
//! test item when its composition key hashes into the held-out eighth (no training motion has that
//! composition), or when it is drawn into the held-out-phrasing eighth (its captions use only
//! phrasings no training caption uses). Registry windows follow the tracker's frozen splits: clips
//! of a test split there are test items here. The prompt suite ([`Corpus::suite`]) is drawn from
//! test items only.
//!
//! Stored as `index.json` (items, captions, splits) and `motions.safetensors` (every item's 38-D
//! frames, one `(frames, 38)` f32 matrix, rows by item offset), both written atomically.

pub mod captions;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use gentrack_compose::caption::{Phrasing, caption, captions as compose_captions};
use gentrack_compose::{Composer, program};
use gentrack_library::Library;
use gentrack_motion::rep38::{self, FRAME_DIM, Motion38};
use gentrack_rng::Noise;
use gentrack_robot::constants::MOTION_FPS;

pub use captions::RegistryCaptions;

#[derive(Debug, thiserror::Error)]
pub enum CorpusError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {field}: {reason}")]
    Field {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error(transparent)]
    Library(#[from] gentrack_library::LibraryError),
    #[error(transparent)]
    Split(#[from] gentrack_splits::SplitError),
}

pub type Result<T> = std::result::Result<T, CorpusError>;

/// Version of the stored layout; 2 since training motions carry widened captions (a corpus
/// built before would train generators on the templates alone).
pub const FORMAT_VERSION: u32 = 2;
/// One composition in this many is held out.
pub const HELD_OUT_COMPOSITION_EVERY: u64 = 8;
/// One remaining procedural motion in this many gets held-out phrasings and is a test item.
pub const HELD_OUT_PHRASING_EVERY: u64 = 8;
/// Captions per training motion from the templates, and rewritings of them as people type them
/// ([`gentrack_compose::widen`]) after those.
pub const CAPTIONS_PER_MOTION: usize = 3;
pub const WIDENED_CAPTIONS_PER_MOTION: usize = 2;
/// Prompts in the evaluation suite (the paper's held-out suite size).
pub const SUITE_PROMPTS: usize = 1024;
/// Motions in the tracker's Wild split ([`Corpus::wild_split`]).
pub const WILD_CLIPS: usize = 32;
/// The Wild split's name in the tracker's split manifests.
pub const WILD_SPLIT: &str = "wild";
/// The tracker's wider training pool ([`Corpus::tracker_pool`]): its name, how many of the
/// corpus's procedural training motions join the base clips, and each one's sampling weight (a
/// clip's is 1; starts are drawn by weight times length, so at 0.25 the 256 motions, 9.3 times
/// the base pool's frames at the default build, take 70 % of the starts).
pub const TRACKER_POOL_SPLIT: &str = "base-corpus";
pub const TRACKER_POOL_MOTIONS: usize = 256;
pub const TRACKER_POOL_WEIGHT: f64 = 0.25;
/// The tracker's validation references ([`Corpus::tracker_validation`]): name and size.
pub const TRACKER_VALIDATION_SPLIT: &str = "tracker-validation";
pub const TRACKER_VALIDATION_MOTIONS: usize = 64;
/// The generator's validation items ([`Corpus::generator_validation`]): name and size (12 batches
/// of R-precision's 32).
pub const GENERATOR_VALIDATION_SPLIT: &str = "generator-validation";
pub const GENERATOR_VALIDATION_MOTIONS: usize = 384;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Train,
    Test,
}

/// Where an item came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Origin {
    /// A window of a registry clip, captioned by hand.
    Registry {
        clip: String,
        start_s: f64,
        end_s: f64,
    },
    /// Motion `index` of the composer under the corpus seed.
    Procedural {
        index: u64,
        program: program::Program,
    },
}

/// Each caption of `items` with the first of them that has it: how a prompt that is a corpus
/// caption finds its motion (a caption two motions share belongs to the first).
pub fn first_item_by_caption<'c>(
    items: impl IntoIterator<Item = &'c Item>,
) -> std::collections::HashMap<&'c str, &'c Item> {
    let mut index = std::collections::HashMap::new();
    for item in items {
        for c in &item.captions {
            index.entry(c.as_str()).or_insert(item);
        }
    }
    index
}

/// One text-motion pair (several captions of one motion).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Item {
    pub id: String,
    pub origin: Origin,
    pub role: Role,
    /// The composition: what a held-out composition holds out.
    pub composition: String,
    pub actions: Vec<String>,
    pub captions: Vec<String>,
    /// `hand` or `procedural`.
    pub written: String,
    /// First row of this item's frames in the motion matrix.
    pub offset: usize,
    pub frames: usize,
}

/// What a test item holds out of training: the kinds of prompt the suite mixes, measured apart
/// (`gentrack corpus suite --held-out`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HeldOut {
    /// A procedural motion of a composition no training item has.
    Composition,
    /// A procedural motion of a composition not held out (one that training items may have),
    /// captioned only in held-out phrasings.
    Phrasing,
    /// A window of a registry clip of the tracker's test splits.
    RegistryClip,
}

impl Item {
    /// What this item holds out of training; `None` for a training item.
    pub fn held_out(&self) -> Option<HeldOut> {
        match (self.role, &self.origin) {
            (Role::Train, _) => None,
            (Role::Test, Origin::Registry { .. }) => Some(HeldOut::RegistryClip),
            (Role::Test, Origin::Procedural { .. }) if held_out_composition(&self.composition) => {
                Some(HeldOut::Composition)
            }
            (Role::Test, Origin::Procedural { .. }) => Some(HeldOut::Phrasing),
        }
    }
}

/// The caption-embedding cache in a corpus folder (`gentrack_text::embed_cached`).
pub const EMBEDDINGS: &str = "embeddings.safetensors";

/// How a corpus is built.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorpusConfig {
    pub seed: u64,
    pub procedural: u64,
}

impl Default for CorpusConfig {
    fn default() -> Self {
        CorpusConfig {
            seed: 0,
            procedural: 5000,
        }
    }
}

/// The corpus: items and their motions.
#[derive(Debug, Clone, PartialEq)]
pub struct Corpus {
    pub config: CorpusConfig,
    pub items: Vec<Item>,
    /// Every item's frames back to back (rows of 38).
    pub frames: Vec<[f32; FRAME_DIM]>,
}

/// Summary numbers for the README.
#[derive(Debug, Clone, Serialize)]
pub struct CorpusStats {
    pub motions: usize,
    pub train_motions: usize,
    pub test_motions: usize,
    pub registry_windows: usize,
    pub procedural_motions: usize,
    pub hours: f64,
    pub captions: usize,
    pub hand_written_captions: usize,
    pub distinct_actions: usize,
    pub distinct_compositions: usize,
    pub words: usize,
    pub vocabulary: usize,
    pub actions: BTreeMap<String, usize>,
}

/// FNV-1a: a hash that stays the same across Rust versions, so held-out compositions do too.
pub fn stable_hash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Whether a composition is held out of training.
pub fn held_out_composition(key: &str) -> bool {
    stable_hash(key).is_multiple_of(HELD_OUT_COMPOSITION_EVERY)
}

fn to_f32(m: &Motion38) -> Vec<[f32; FRAME_DIM]> {
    m.data.iter().map(|f| f.map(|x| x as f32)).collect()
}

/// One procedural item (without its offset), a pure function of seed and index.
fn procedural_item(composer: &Composer, seed: u64, index: u64) -> (Item, Vec<[f32; FRAME_DIM]>) {
    let mut n = Noise::fork(seed, index);
    let prog = program::draw_program(&mut n);
    let key = prog.key();
    let held_comp = held_out_composition(&key);
    let held_phrase = !held_comp
        && Noise::fork(seed ^ 0x5EED, index).below(HELD_OUT_PHRASING_EVERY as usize) == 0;
    let caps = if held_phrase {
        vec![caption(&prog, &mut n, Phrasing::HeldOut)]
    } else {
        let mut c = compose_captions(&prog, &mut n, Phrasing::Train, CAPTIONS_PER_MOTION);
        if held_comp {
            c.push(caption(&prog, &mut n, Phrasing::HeldOut));
        } else {
            // From a stream of their own, so the templates' draws, and every test item, stay
            // what they were before captions were widened.
            let mut w = Noise::fork(seed ^ 0x51DE, index);
            let wide = gentrack_compose::widen::widened(&c, &mut w, WIDENED_CAPTIONS_PER_MOTION);
            c.extend(wide);
        }
        c
    };
    let clip = composer.render(&prog).clip;
    let (motion, _) = rep38::encode(&clip);
    let frames = to_f32(&motion);
    let item = Item {
        id: format!("procedural/{seed}/{index:06}"),
        role: if held_comp || held_phrase {
            Role::Test
        } else {
            Role::Train
        },
        composition: key,
        actions: prog.actions(),
        captions: caps,
        written: "procedural".into(),
        offset: 0,
        frames: frames.len(),
        origin: Origin::Procedural {
            index,
            program: prog,
        },
    };
    (item, frames)
}

impl Corpus {
    /// Builds the corpus: registry windows from `library`, then `config.procedural` composed
    /// motions over `threads` threads (the result does not depend on the thread count).
    /// `progress` is called with the number of procedural motions done.
    pub fn build(
        library: &Library,
        captions: &RegistryCaptions,
        splits: &gentrack_splits::SplitSet,
        composer: &Composer,
        config: CorpusConfig,
        threads: usize,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<Corpus> {
        let test_clips: BTreeSet<String> = splits
            .test_splits()
            .flat_map(|s| s.ids().map(str::to_owned).collect::<Vec<_>>())
            .collect();
        let mut items = Vec::new();
        let mut frames: Vec<[f32; FRAME_DIM]> = Vec::new();
        for c in &captions.clips {
            let entry = library.get(&c.id)?;
            if !entry.valid {
                continue;
            }
            let clip = library.load(&c.id)?;
            for w in &c.windows {
                let start = (w.start_s * clip.fps).round() as usize;
                let end = ((w.end_s * clip.fps).round() as usize + 1).min(clip.frames());
                if end <= start + 1 {
                    return Err(CorpusError::Field {
                        path: PathBuf::from("assets/captions/registry.toml"),
                        field: format!("clip `{}`.window {}..{}", c.id, w.start_s, w.end_s),
                        reason: format!("outside the clip's {:.2} s", clip.duration_s()),
                    });
                }
                let (motion, _) = rep38::encode(&clip.window(start, end));
                let rows = to_f32(&motion);
                items.push(Item {
                    id: format!("registry/{}@{:.1}-{:.1}", c.id, w.start_s, w.end_s),
                    origin: Origin::Registry {
                        clip: c.id.clone(),
                        start_s: w.start_s,
                        end_s: w.end_s,
                    },
                    role: if test_clips.contains(&c.id) {
                        Role::Test
                    } else {
                        Role::Train
                    },
                    composition: w.actions.join(" | "),
                    actions: w.actions.clone(),
                    captions: w.captions.clone(),
                    written: w.written.clone(),
                    offset: frames.len(),
                    frames: rows.len(),
                });
                frames.extend(rows);
            }
        }
        let threads = threads.max(1) as u64;
        let done = std::sync::atomic::AtomicU64::new(0);
        let mut parts: Vec<Vec<(Item, Vec<[f32; FRAME_DIM]>)>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads)
                .map(|t| {
                    let done = &done;
                    s.spawn(move || {
                        (0..config.procedural)
                            .filter(|i| i % threads == t)
                            .map(|i| {
                                let r = procedural_item(composer, config.seed, i);
                                progress(
                                    done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                                );
                                r
                            })
                            .collect()
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("composer thread"))
                .collect()
        });
        let mut by_index: Vec<(Item, Vec<[f32; FRAME_DIM]>)> =
            parts.iter_mut().flat_map(std::mem::take).collect();
        by_index.sort_by_key(|(item, _)| match item.origin {
            Origin::Procedural { index, .. } => index,
            Origin::Registry { .. } => 0,
        });
        for (mut item, rows) in by_index {
            item.offset = frames.len();
            frames.extend(rows);
            items.push(item);
        }
        Ok(Corpus {
            config,
            items,
            frames,
        })
    }

    /// The 38-D motion of an item.
    pub fn motion(&self, item: &Item) -> Motion38 {
        Motion38 {
            fps: MOTION_FPS,
            data: self.frames[item.offset..item.offset + item.frames]
                .iter()
                .map(|f| f.map(f64::from))
                .collect(),
        }
    }

    pub fn get(&self, id: &str) -> Option<&Item> {
        self.items.iter().find(|i| i.id == id)
    }

    /// An item's motion as a clip (in its canonical frame: starting at the origin, heading +x).
    pub fn clip(&self, item: &Item) -> Result<gentrack_motion::Clip> {
        rep38::decode(&self.motion(item)).map_err(|e| CorpusError::Field {
            path: PathBuf::from("motions.safetensors"),
            field: item.id.clone(),
            reason: e.to_string(),
        })
    }

    /// The tracker's Wild split, the paper's Wild-G1 analogue: [`WILD_CLIPS`] procedural motions of
    /// held-out compositions (so of no training item's composition), the first by index of each
    /// distinct composition. Evaluation-only: no training pool holds
    /// these motions or their compositions ([`gentrack_splits::SplitSet::check`]).
    pub fn wild_split(&self) -> Result<gentrack_splits::Split> {
        let mut seen = BTreeSet::new();
        let mut entries = Vec::new();
        for item in self.items_of(Role::Test) {
            if entries.len() == WILD_CLIPS {
                break;
            }
            let held = matches!(item.origin, Origin::Procedural { .. })
                && held_out_composition(&item.composition);
            if held && seen.insert(item.composition.as_str()) {
                entries.push(self.reference(item, 1.0)?);
            }
        }
        Ok(gentrack_splits::Split {
            name: WILD_SPLIT.into(),
            role: gentrack_splits::Role::Test,
            clips: vec![],
            externals: vec![],
            corpus: entries,
            path: PathBuf::new(),
        })
    }

    /// The tracker's wider training pool ([`TRACKER_POOL_SPLIT`]): the clips of `base` (the
    /// tracker's base pool) and the first [`TRACKER_POOL_MOTIONS`] procedural training motions by
    /// index, each at weight [`TRACKER_POOL_WEIGHT`]: references only, their compositions none
    /// that any test item has (the Wild split's among them), their phrasings none held out.
    pub fn tracker_pool(&self, base: &gentrack_splits::Split) -> Result<gentrack_splits::Split> {
        let corpus = self
            .items_of(Role::Train)
            .filter(|i| matches!(i.origin, Origin::Procedural { .. }))
            .take(TRACKER_POOL_MOTIONS)
            .map(|i| self.reference(i, TRACKER_POOL_WEIGHT))
            .collect::<Result<Vec<_>>>()?;
        Ok(gentrack_splits::Split {
            name: TRACKER_POOL_SPLIT.into(),
            role: gentrack_splits::Role::Train,
            clips: base.clips.clone(),
            externals: vec![],
            corpus,
            path: PathBuf::new(),
        })
    }

    /// The tracker's validation references ([`TRACKER_VALIDATION_SPLIT`]): the
    /// [`TRACKER_VALIDATION_MOTIONS`] procedural training motions after the wider pool's, so in
    /// no training pool and no test split, like the Wild split's motions but of training
    /// compositions: where a tracker is chosen (never on a test split).
    pub fn tracker_validation(&self) -> Result<gentrack_splits::Split> {
        let corpus = self
            .items_of(Role::Train)
            .filter(|i| matches!(i.origin, Origin::Procedural { .. }))
            .skip(TRACKER_POOL_MOTIONS)
            .take(TRACKER_VALIDATION_MOTIONS)
            .map(|i| self.reference(i, 1.0))
            .collect::<Result<Vec<_>>>()?;
        Ok(gentrack_splits::Split {
            name: TRACKER_VALIDATION_SPLIT.into(),
            role: gentrack_splits::Role::Train,
            clips: vec![],
            externals: vec![],
            corpus,
            path: PathBuf::new(),
        })
    }

    /// The generator's validation items ([`GENERATOR_VALIDATION_SPLIT`]): the
    /// [`GENERATOR_VALIDATION_MOTIONS`] procedural training motions after the tracker's
    /// validation references, of training compositions and phrasings. No generator trains on them
    /// ([`Corpus::generator_training`]); its recipes and sampling settings are chosen on them,
    /// never on the test suite.
    pub fn generator_validation(&self) -> impl Iterator<Item = &Item> {
        self.items_of(Role::Train)
            .filter(|i| matches!(i.origin, Origin::Procedural { .. }))
            .skip(TRACKER_POOL_MOTIONS + TRACKER_VALIDATION_MOTIONS)
            .take(GENERATOR_VALIDATION_MOTIONS)
    }

    /// What a generator trains on: the training items less [`Corpus::generator_validation`].
    pub fn generator_training(&self) -> Vec<&Item> {
        let held: BTreeSet<&str> = self.generator_validation().map(|i| i.id.as_str()).collect();
        self.items_of(Role::Train)
            .filter(|i| !held.contains(i.id.as_str()))
            .collect()
    }

    /// The generator's validation prompts: each validation item's first caption, in index order.
    pub fn generator_validation_prompts(&self) -> Vec<String> {
        self.generator_validation()
            .filter_map(|i| i.captions.first().cloned())
            .collect()
    }

    /// The generator's validation prompts in wording it has not read: each validation item's
    /// first caption that [`gentrack_compose::reword::reword`] changes, reworded, with its item
    /// (an item none of whose captions has a word to swap is left out).
    pub fn generator_validation_reworded(&self) -> Vec<(String, &Item)> {
        self.generator_validation()
            .filter_map(|i| {
                i.captions
                    .iter()
                    .find_map(|c| gentrack_compose::reword::reword(c))
                    .map(|text| (text, i))
            })
            .collect()
    }

    /// A split's entry for `item`, hashed as decoded.
    fn reference(&self, item: &Item, weight: f64) -> Result<gentrack_splits::CorpusRef> {
        Ok(gentrack_splits::CorpusRef {
            id: item.id.clone(),
            frames: item.frames,
            hash: gentrack_library::content_hash(&self.clip(item)?),
            composition: Some(item.composition.clone()),
            weight,
        })
    }

    /// The training item `id` as a tracker reference's clip, refused (naming `field` of the
    /// manifest `path`) unless the corpus holds it as a procedural training motion of
    /// `composition` with the manifest's `hash`: what a training pool's corpus entry must be.
    pub fn training_clip(
        &self,
        entry: &gentrack_splits::CorpusRef,
        path: &Path,
        field: &str,
    ) -> Result<gentrack_motion::Clip> {
        let bad = |reason: String| CorpusError::Field {
            path: path.to_owned(),
            field: field.to_owned(),
            reason,
        };
        let item = self.get(&entry.id).ok_or_else(|| {
            bad(format!(
                "`{}` is not in the corpus (built with other settings?)",
                entry.id
            ))
        })?;
        if item.role != Role::Train || !matches!(item.origin, Origin::Procedural { .. }) {
            return Err(bad(format!(
                "`{}` is not a procedural training motion of the corpus: a training pool takes no test item",
                entry.id
            )));
        }
        if held_out_composition(&item.composition)
            || entry.composition.as_deref() != Some(item.composition.as_str())
        {
            return Err(bad(format!(
                "`{}`: the manifest's composition {:?} is not the corpus's training composition `{}`",
                entry.id, entry.composition, item.composition
            )));
        }
        let clip = self.clip(item)?;
        let hash = gentrack_library::content_hash(&clip);
        if hash != entry.hash {
            return Err(bad(format!(
                "`{}` hashes to {hash} in the corpus, the manifest says {}",
                entry.id, entry.hash
            )));
        }
        Ok(clip)
    }

    pub fn items_of(&self, role: Role) -> impl Iterator<Item = &Item> {
        self.items.iter().filter(move |i| i.role == role)
    }

    /// The evaluation suite: [`SUITE_PROMPTS`] captions of test items, one per item in a seeded
    /// order, cycling through further captions only if the test items run out.
    pub fn suite(&self, seed: u64) -> Vec<String> {
        let mut test: Vec<&Item> = self.items_of(Role::Test).collect();
        if test.is_empty() {
            return Vec::new();
        }
        Noise::new(seed).shuffle(&mut test);
        let mut out = Vec::with_capacity(SUITE_PROMPTS);
        let mut round = 0;
        while out.len() < SUITE_PROMPTS && round < 16 {
            for item in &test {
                // Held-out phrasings last in each list: the suite prefers them.
                let k = item.captions.len().saturating_sub(1 + round);
                if round < item.captions.len() && out.len() < SUITE_PROMPTS {
                    out.push(item.captions[k].clone());
                }
            }
            round += 1;
        }
        out
    }

    pub fn stats(&self) -> CorpusStats {
        let mut actions: BTreeMap<String, usize> = BTreeMap::new();
        let mut vocab = BTreeSet::new();
        let mut words = 0;
        for item in &self.items {
            for a in &item.actions {
                *actions.entry(a.clone()).or_default() += 1;
            }
            for c in &item.captions {
                for w in c
                    .split(|ch: char| !ch.is_alphanumeric())
                    .filter(|w| !w.is_empty())
                {
                    words += 1;
                    vocab.insert(w.to_lowercase());
                }
            }
        }
        let count = |f: &dyn Fn(&Item) -> bool| self.items.iter().filter(|i| f(i)).count();
        CorpusStats {
            motions: self.items.len(),
            train_motions: count(&|i| i.role == Role::Train),
            test_motions: count(&|i| i.role == Role::Test),
            registry_windows: count(&|i| matches!(i.origin, Origin::Registry { .. })),
            procedural_motions: count(&|i| matches!(i.origin, Origin::Procedural { .. })),
            hours: self.frames.len() as f64 / MOTION_FPS / 3600.0,
            captions: self.items.iter().map(|i| i.captions.len()).sum(),
            hand_written_captions: self
                .items
                .iter()
                .filter(|i| i.written == "hand")
                .map(|i| i.captions.len())
                .sum(),
            distinct_actions: actions.len(),
            distinct_compositions: self
                .items
                .iter()
                .map(|i| i.composition.as_str())
                .collect::<BTreeSet<_>>()
                .len(),
            words,
            vocabulary: vocab.len(),
            actions,
        }
    }

    /// Writes `dir/index.json` and `dir/motions.safetensors`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|source| CorpusError::Io {
            path: dir.to_owned(),
            source,
        })?;
        let bytes: Vec<u8> = self
            .frames
            .iter()
            .flatten()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let view = safetensors::tensor::TensorView::new(
            safetensors::Dtype::F32,
            vec![self.frames.len(), FRAME_DIM],
            &bytes,
        )
        .map_err(|e| self.field(dir, "motions", e.to_string()))?;
        let blob = safetensors::serialize([("frames", view)], None)
            .map_err(|e| self.field(dir, "motions", e.to_string()))?;
        let motions = dir.join("motions.safetensors");
        gentrack_atomic::write_bytes(&motions, &blob).map_err(|source| CorpusError::Io {
            path: motions,
            source,
        })?;
        let index = Index {
            version: FORMAT_VERSION,
            config: self.config,
            total_frames: self.frames.len(),
            items: self.items.clone(),
        };
        let json = serde_json::to_vec(&index).expect("index serialises");
        let path = dir.join("index.json");
        gentrack_atomic::write_bytes(&path, &json)
            .map_err(|source| CorpusError::Io { path, source })
    }

    fn field(&self, dir: &Path, field: &str, reason: String) -> CorpusError {
        CorpusError::Field {
            path: dir.to_owned(),
            field: field.into(),
            reason,
        }
    }

    /// Reads a corpus written by [`Corpus::save`], checking that index and motions agree.
    pub fn load(dir: &Path) -> Result<Corpus> {
        let path = dir.join("index.json");
        let bad = |path: &Path, field: &str, reason: String| CorpusError::Field {
            path: path.to_owned(),
            field: field.into(),
            reason,
        };
        let text = std::fs::read(&path).map_err(|source| CorpusError::Io {
            path: path.clone(),
            source,
        })?;
        let index: Index =
            serde_json::from_slice(&text).map_err(|e| bad(&path, "index", e.to_string()))?;
        if index.version != FORMAT_VERSION {
            return Err(bad(
                &path,
                "version",
                format!(
                    "{} (this build reads {FORMAT_VERSION}): rebuild the corpus",
                    index.version
                ),
            ));
        }
        let mpath = dir.join("motions.safetensors");
        let blob = std::fs::read(&mpath).map_err(|source| CorpusError::Io {
            path: mpath.clone(),
            source,
        })?;
        let st = safetensors::SafeTensors::deserialize(&blob)
            .map_err(|e| bad(&mpath, "file", e.to_string()))?;
        let t = st
            .tensor("frames")
            .map_err(|e| bad(&mpath, "frames", e.to_string()))?;
        if t.dtype() != safetensors::Dtype::F32 || t.shape() != [index.total_frames, FRAME_DIM] {
            return Err(bad(
                &mpath,
                "frames",
                format!(
                    "{:?} {:?}, the index says F32 [{}, {FRAME_DIM}]",
                    t.dtype(),
                    t.shape(),
                    index.total_frames
                ),
            ));
        }
        let frames: Vec<[f32; FRAME_DIM]> = t
            .data()
            .chunks_exact(4 * FRAME_DIM)
            .map(|row| {
                std::array::from_fn(|k| {
                    f32::from_le_bytes(row[4 * k..4 * k + 4].try_into().expect("4 bytes"))
                })
            })
            .collect();
        for item in &index.items {
            if item.offset + item.frames > frames.len() {
                return Err(bad(
                    &path,
                    &format!("items[{}]", item.id),
                    "frames beyond the motion matrix".into(),
                ));
            }
        }
        Ok(Corpus {
            config: index.config,
            items: index.items,
            frames,
        })
    }
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Index {
    version: u32,
    config: CorpusConfig,
    total_frames: usize,
    items: Vec<Item>,
}

#[cfg(test)]
mod tests;
