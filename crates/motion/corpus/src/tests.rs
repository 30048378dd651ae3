use std::sync::OnceLock;

use gentrack_compose::Composer;
use gentrack_library::Library;
use gentrack_splits::SplitSet;

use crate::{Corpus, CorpusConfig, HeldOut, Origin, RegistryCaptions, Role, held_out_composition};

/// The registry library in a scratch folder, built once for this test binary.
fn library() -> &'static (tempfile::TempDir, Library) {
    static LIB: OnceLock<(tempfile::TempDir, Library)> = OnceLock::new();
    LIB.get_or_init(|| {
        let cache = gentrack_assets::AssetCache::locate().unwrap();
        let assets =
            gentrack_assets::Manifest::load(&gentrack_assets::manifest_path().unwrap()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut library = Library::open(dir.path()).unwrap();
        let prepared =
            gentrack_library::registry::prepare_registry(&cache, &assets, |_| {}).unwrap();
        library.commit(prepared).unwrap();
        (dir, library)
    })
}

fn build(procedural: u64, threads: usize) -> Corpus {
    let composer = Composer::new(gentrack_motion::g1_model().unwrap());
    Corpus::build(
        &library().1,
        &RegistryCaptions::committed().unwrap(),
        &SplitSet::committed().unwrap(),
        &composer,
        CorpusConfig {
            seed: 9,
            procedural,
        },
        threads,
        &|_| {},
    )
    .unwrap()
}

#[test]
fn every_registry_clip_is_captioned_and_every_window_lies_inside_its_clip() {
    let caps = RegistryCaptions::committed().unwrap();
    let lib = &library().1;
    for entry in lib.entries() {
        let c = caps
            .clips
            .iter()
            .find(|c| c.id == entry.id.as_str())
            .unwrap_or_else(|| panic!("{} has no captions", entry.id));
        for w in &c.windows {
            assert!(w.end_s <= entry.duration_s + 0.05, "{}: {w:?}", entry.id);
            assert!(w.captions.len() >= 2, "{}: paraphrases", entry.id);
        }
    }
    assert_eq!(caps.clips.len(), lib.len());
}

#[test]
fn a_bad_window_is_refused_with_file_field_and_reason() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("captions.toml");
    std::fs::write(
        &path,
        "[[clip]]\nid = \"a/b\"\nnote = \"\"\n[[clip.window]]\nstart_s = 0.0\nend_s = 12.0\n\
         written = \"hand\"\nactions = [\"walk\"]\ncaptions = [\"A person walks.\"]\n",
    )
    .unwrap();
    let err = RegistryCaptions::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("captions.toml") && err.contains("window[0].end_s"),
        "{err}"
    );
    assert!(err.contains("exceeds 10 s"), "{err}");
}

#[test]
fn the_corpus_is_a_function_of_its_seed_and_splits_hold_out_compositions() {
    let a = build(60, 2);
    let b = build(60, 1);
    assert_eq!(a, b, "the thread count changed the corpus");
    let registry = a
        .items
        .iter()
        .filter(|i| matches!(i.origin, Origin::Registry { .. }))
        .count();
    assert!(registry >= 25, "{registry} registry windows");
    // The tracker's held-out registry clips are test items here too.
    let splits = SplitSet::committed().unwrap();
    for split in splits.test_splits() {
        for id in split.ids() {
            for item in &a.items {
                if let Origin::Registry { clip, .. } = &item.origin
                    && clip == id
                {
                    assert_eq!(item.role, Role::Test, "{}", item.id);
                }
            }
        }
    }
    let train_compositions: std::collections::HashSet<&str> = a
        .items_of(Role::Train)
        .filter(|i| matches!(i.origin, Origin::Procedural { .. }))
        .map(|i| i.composition.as_str())
        .collect();
    let train_captions: std::collections::HashSet<&str> = a
        .items_of(Role::Train)
        .flat_map(|i| i.captions.iter().map(String::as_str))
        .collect();
    let mut held = 0;
    for item in a.items_of(Role::Test) {
        if held_out_composition(&item.composition) {
            held += 1;
            assert!(
                !train_compositions.contains(item.composition.as_str()),
                "{}",
                item.id
            );
        }
        assert!(
            item.captions
                .iter()
                .all(|c| !train_captions.contains(c.as_str()))
                || matches!(item.origin, Origin::Registry { .. }),
            "{}",
            item.id
        );
    }
    assert!(held > 0, "no held-out composition in 60 motions");
    // The Wild split: held-out compositions only, one motion each, hashed as decoded.
    let wild = a.wild_split().unwrap();
    assert!(!wild.corpus.is_empty() && wild.corpus.len() <= crate::WILD_CLIPS);
    let mut compositions = std::collections::HashSet::new();
    for entry in &wild.corpus {
        let item = a.get(&entry.id).unwrap();
        assert_eq!(item.role, Role::Test, "{}", item.id);
        assert!(
            matches!(item.origin, Origin::Procedural { .. }),
            "{}",
            item.id
        );
        assert!(!train_compositions.contains(item.composition.as_str()));
        assert!(
            compositions.insert(item.composition.as_str()),
            "{}",
            item.id
        );
        let clip = a.clip(item).unwrap();
        assert_eq!((clip.frames(), entry.frames), (item.frames, item.frames));
        assert_eq!(entry.hash, gentrack_library::content_hash(&clip));
    }
    let text = wild.to_manifest("a header");
    assert!(text.starts_with("# a header\n"), "{text}");
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("wild.toml"), &text).unwrap();
    let back = gentrack_splits::Split::load(&dir.path().join("wild.toml")).unwrap();
    assert_eq!(back.corpus, wild.corpus);
    for item in &a.items {
        let m = a.motion(item);
        assert_eq!(m.data.len(), item.frames);
        assert_eq!(
            m.data[0][0], 0.0,
            "{}: frame 0 has no displacement",
            item.id
        );
    }
}

#[test]
fn a_saved_corpus_loads_back_and_a_damaged_one_is_refused() {
    let c = build(12, 2);
    let dir = tempfile::tempdir().unwrap();
    c.save(dir.path()).unwrap();
    let back = Corpus::load(dir.path()).unwrap();
    assert_eq!(back, c);
    let stats = back.stats();
    assert_eq!(stats.motions, c.items.len());
    assert!(
        stats.hand_written_captions > 50 && stats.vocabulary > 100,
        "{stats:?}"
    );
    let suite = back.suite(0);
    assert!(!suite.is_empty() && suite.len() <= crate::SUITE_PROMPTS);
    let test_captions: std::collections::HashSet<&str> = back
        .items_of(Role::Test)
        .flat_map(|i| i.captions.iter().map(String::as_str))
        .collect();
    assert!(suite.iter().all(|p| test_captions.contains(p.as_str())));
    std::fs::write(dir.path().join("motions.safetensors"), b"nonsense").unwrap();
    let err = Corpus::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("motions.safetensors"), "{err}");
}

#[test]
fn the_trackers_wider_pool_takes_training_motions_only_and_each_is_checked_against_the_corpus() {
    let corpus = build(60, 2);
    let set = SplitSet::committed().unwrap();
    let base = set.training_pool("base").unwrap();
    let pool = corpus.tracker_pool(base).unwrap();
    assert_eq!(pool.role, gentrack_splits::Role::Train);
    assert_eq!(pool.clips, base.clips);
    assert!(!pool.corpus.is_empty());
    let path = std::path::Path::new("pool.toml");
    for (k, entry) in pool.corpus.iter().enumerate() {
        let item = corpus.get(&entry.id).unwrap();
        assert_eq!(item.role, Role::Train, "{}", item.id);
        assert!(!held_out_composition(&item.composition), "{}", item.id);
        assert_eq!(entry.weight, crate::TRACKER_POOL_WEIGHT);
        let clip = corpus
            .training_clip(entry, path, &format!("corpus[{k}]"))
            .unwrap();
        assert_eq!(clip.frames(), item.frames);
    }
    // What a pool may not hold: a test item, a composition other than the corpus's, another hash.
    let test_item = corpus
        .items_of(Role::Test)
        .find(|i| matches!(i.origin, Origin::Procedural { .. }))
        .unwrap();
    let entry = &pool.corpus[0];
    let refused = |e: gentrack_splits::CorpusRef, what: &str| {
        let err = corpus
            .training_clip(&e, path, "corpus[3]")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("pool.toml") && err.contains("corpus[3]") && err.contains(what),
            "{err}"
        );
    };
    refused(
        gentrack_splits::CorpusRef {
            id: test_item.id.clone(),
            composition: Some(test_item.composition.clone()),
            ..entry.clone()
        },
        "takes no test item",
    );
    refused(
        gentrack_splits::CorpusRef {
            composition: Some("walk | wave".into()),
            ..entry.clone()
        },
        "composition",
    );
    refused(
        gentrack_splits::CorpusRef {
            hash: "0".repeat(64),
            ..entry.clone()
        },
        "hashes to",
    );
    // The validation references come after the pool's: no motion in both.
    let validation = corpus.tracker_validation().unwrap();
    for v in &validation.corpus {
        assert!(pool.corpus.iter().all(|p| p.id != v.id), "{}", v.id);
        corpus.training_clip(v, path, "corpus[0]").unwrap();
    }
    // Written and read back, the manifest passes the split checks beside the committed splits.
    let dir = tempfile::tempdir().unwrap();
    for s in &set.splits {
        if s.name != pool.name {
            std::fs::write(
                dir.path().join(format!("{}.toml", s.name)),
                s.to_manifest(""),
            )
            .unwrap();
        }
    }
    std::fs::write(dir.path().join("pool.toml"), pool.to_manifest("")).unwrap();
    let back = SplitSet::load_dir(dir.path()).unwrap();
    assert_eq!(back.training_pool(&pool.name).unwrap().corpus, pool.corpus);
}

#[test]
fn the_generators_validation_items_are_training_motions_no_generator_or_tracker_pool_trains_on() {
    let corpus = build(600, 2);
    let validation: Vec<&crate::Item> = corpus.generator_validation().collect();
    let training = corpus.generator_training();
    assert!(!validation.is_empty() && validation.len() <= crate::GENERATOR_VALIDATION_MOTIONS);
    let base = SplitSet::committed().unwrap();
    let pool = corpus
        .tracker_pool(base.training_pool("base").unwrap())
        .unwrap();
    let tracker_validation = corpus.tracker_validation().unwrap();
    for item in &validation {
        assert_eq!(item.role, Role::Train, "{}", item.id);
        assert!(matches!(item.origin, Origin::Procedural { .. }));
        assert!(training.iter().all(|t| t.id != item.id), "{}", item.id);
        let in_split = |s: &gentrack_splits::Split| s.corpus.iter().any(|r| r.id == item.id);
        assert!(
            !in_split(&pool) && !in_split(&tracker_validation),
            "{}",
            item.id
        );
    }
    // Together they are the training items, each once.
    assert_eq!(
        validation.len() + training.len(),
        corpus.items_of(Role::Train).count()
    );
    // Training motions carry rewritten captions after the templates'; test motions none.
    let mean_captions = |role: Role| {
        let items: Vec<&crate::Item> = corpus
            .items_of(role)
            .filter(|i| matches!(i.origin, Origin::Procedural { .. }))
            .collect();
        items.iter().map(|i| i.captions.len()).sum::<usize>() as f64 / items.len() as f64
    };
    let templates = crate::CAPTIONS_PER_MOTION as f64;
    assert!(
        mean_captions(Role::Train) > templates + 1.5,
        "{}",
        mean_captions(Role::Train)
    );
    assert!(
        mean_captions(Role::Test) <= templates + 1.0,
        "{}",
        mean_captions(Role::Test)
    );
    let prompts = corpus.generator_validation_prompts();
    assert_eq!(prompts.len(), validation.len());
    for (p, item) in prompts.iter().zip(&validation) {
        assert_eq!(p, &item.captions[0]);
    }
}

#[test]
fn every_test_item_names_what_it_holds_out() {
    let corpus = build(60, 2);
    let train_compositions: std::collections::HashSet<&str> = corpus
        .items_of(Role::Train)
        .map(|i| i.composition.as_str())
        .collect();
    let mut seen = std::collections::BTreeMap::new();
    for item in &corpus.items {
        let kind = item.held_out();
        assert_eq!(kind.is_none(), item.role == Role::Train, "{}", item.id);
        match kind {
            Some(HeldOut::Composition) => {
                assert!(
                    !train_compositions.contains(item.composition.as_str()),
                    "{}",
                    item.id
                )
            }
            Some(HeldOut::Phrasing) => {
                assert!(!held_out_composition(&item.composition), "{}", item.id);
                assert!(
                    matches!(item.origin, Origin::Procedural { .. }),
                    "{}",
                    item.id
                )
            }
            Some(HeldOut::RegistryClip) => {
                assert!(
                    matches!(item.origin, Origin::Registry { .. }),
                    "{}",
                    item.id
                )
            }
            None => {}
        }
        *seen.entry(kind).or_insert(0) += 1;
    }
    // Every kind occurs, so the suite's kinds can be measured apart.
    assert_eq!(seen.len(), 4, "{seen:?}");
}
