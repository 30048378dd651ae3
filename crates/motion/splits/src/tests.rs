use super::*;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const H1: &str = "1111111111111111111111111111111111111111111111111111111111111111";
const H2: &str = "2222222222222222222222222222222222222222222222222222222222222222";

fn manifest(name: &str, role: &str, clips: &[(&str, &str)]) -> String {
    let mut s = format!("name = \"{name}\"\nrole = \"{role}\"\n");
    for (id, rec) in clips {
        s += &format!("[[clip]]\nid = \"{id}\"\nrecording = \"{rec}\"\nhash = \"{H1}\"\n");
    }
    s
}

#[test]
fn the_committed_splits_are_disjoint_and_match_the_registry_library() {
    let set = SplitSet::committed().unwrap();
    let base = set.training_pool("base").unwrap();
    assert!(base.clips.len() >= 10, "{}", base.clips.len());
    assert!(set.test_splits().count() >= 2);
    // Build the registry library in a scratch folder and hold every manifest against it.
    let cache = gentrack_assets::AssetCache::locate().unwrap();
    let assets =
        gentrack_assets::Manifest::load(&gentrack_assets::manifest_path().unwrap()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut library = Library::open(dir.path()).unwrap();
    let prepared = gentrack_library::registry::prepare_registry(&cache, &assets, |_| {}).unwrap();
    library.commit(prepared).unwrap();
    for split in &set.splits {
        split.verify(&library).unwrap();
        for c in &split.clips {
            let entry = library.get(&c.id).unwrap();
            assert!(
                entry.valid,
                "{}: {} is not structurally valid",
                split.name, c.id
            );
        }
    }
    // The test splits are refused as a training pool.
    for t in set.test_splits() {
        assert!(matches!(
            set.training_pool(&t.name),
            Err(SplitError::TestPool(_))
        ));
    }
}

#[test]
fn a_clip_or_recording_in_train_and_test_is_a_leak() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "a.toml",
        &manifest("a", "train", &[("x/1", "x/r1"), ("x/2", "x/r2")]),
    );
    write(
        dir.path(),
        "b.toml",
        &manifest("b", "test", &[("x/2", "x/r9")]),
    );
    let err = SplitSet::load_dir(dir.path()).unwrap_err().to_string();
    assert!(
        err.contains("clip `x/2`") && err.contains("`a`") && err.contains("`b`"),
        "{err}"
    );
    write(
        dir.path(),
        "b.toml",
        &manifest("b", "test", &[("x/3", "x/r1")]),
    );
    let err = SplitSet::load_dir(dir.path()).unwrap_err().to_string();
    assert!(err.contains("recording `x/r1`"), "{err}");
    write(
        dir.path(),
        "b.toml",
        &manifest("b", "test", &[("x/3", "x/r3")]),
    );
    let set = SplitSet::load_dir(dir.path()).unwrap();
    assert!(set.training_pool("a").is_ok());
    assert!(set.training_pool("b").is_err());
}

#[test]
fn bad_manifests_name_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "bad.toml",
        "name = \"s\"\nrole = \"train\"\n[[clip]]\nid = \"a\"\nrecording = \"r\"\nhash = \"xyz\"\n",
    );
    let err = Split::load(&p).unwrap_err().to_string();
    assert!(
        err.contains("bad.toml") && err.contains("clip[0].hash"),
        "{err}"
    );
    let p = write(dir.path(), "role.toml", "name = \"s\"\nrole = \"dev\"\n");
    let err = Split::load(&p).unwrap_err().to_string();
    assert!(err.contains("role.toml") && err.contains("dev"), "{err}");
    let p = write(
        dir.path(),
        "twice.toml",
        &format!(
            "name = \"s\"\nrole = \"test\"\n[[clip]]\nid = \"a\"\nrecording = \"r\"\nhash = \"{H1}\"\n[[clip]]\nid = \"a\"\nrecording = \"q\"\nhash = \"{H2}\"\n"
        ),
    );
    let err = Split::load(&p).unwrap_err().to_string();
    assert!(err.contains("clip[1].id") && err.contains("twice"), "{err}");
}

#[test]
fn clip_weights_default_to_one_and_must_be_positive() {
    let dir = tempfile::tempdir().unwrap();
    let plain = write(
        dir.path(),
        "p.toml",
        &manifest("p", "train", &[("x/1", "x/r1")]),
    );
    assert_eq!(Split::load(&plain).unwrap().clips[0].weight, 1.0);
    let weighted = manifest("w", "train", &[("x/1", "x/r1")]) + "weight = 2.5\n";
    let path = write(dir.path(), "w.toml", &weighted);
    assert_eq!(Split::load(&path).unwrap().clips[0].weight, 2.5);
    let bad = manifest("b", "train", &[("x/1", "x/r1")]) + "weight = -1.0\n";
    let path = write(dir.path(), "b.toml", &bad);
    let err = Split::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("b.toml") && err.contains("clip[0].weight"),
        "{err}"
    );
}

#[test]
fn a_training_pool_takes_corpus_motions_only_of_compositions_no_test_split_holds() {
    let dir = tempfile::tempdir().unwrap();
    let entry = |id: &str, hash: &str, composition: Option<&str>| {
        let mut e = format!("[[corpus]]\nid = \"{id}\"\nframes = 90\nhash = \"{hash}\"\n");
        if let Some(k) = composition {
            e += &format!("composition = \"{k}\"\nweight = 0.5\n");
        }
        e
    };
    let header = |name: &str, role: &str| format!("name = \"{name}\"\nrole = \"{role}\"\n");
    let wild = header("wild", "test") + &entry("procedural/0/000001", H1, Some("walk | wave"));
    write(dir.path(), "wild.toml", &wild);
    let split = Split::load(&dir.path().join("wild.toml")).unwrap();
    assert_eq!(split.ids().collect::<Vec<_>>(), ["procedural/0/000001"]);
    // A pool motion must say its composition, so that the check can compare it.
    let unnamed = write(
        dir.path(),
        "unnamed.toml",
        &(header("u", "train") + &entry("procedural/0/000002", H2, None)),
    );
    let err = Split::load(&unnamed).unwrap_err().to_string();
    assert!(
        err.contains("unnamed.toml") && err.contains("corpus[0].composition"),
        "{err}"
    );
    std::fs::remove_file(&unnamed).unwrap();
    // Another composition is a training reference with its weight.
    let pool = header("pool", "train") + &entry("procedural/0/000002", H2, Some("jog | turn"));
    write(dir.path(), "pool.toml", &pool);
    let set = SplitSet::load_dir(dir.path()).unwrap();
    let pool = set.training_pool("pool").unwrap();
    assert_eq!(pool.corpus[0].weight, 0.5);
    // The test split's composition under another motion id, or its motion itself, is a leak.
    for (name, id) in [
        ("same-composition", "procedural/0/000003"),
        ("same-motion", "procedural/0/000001"),
    ] {
        let leak = header(name, "train") + &entry(id, H2, Some("walk | wave"));
        let path = write(dir.path(), &format!("{name}.toml"), &leak);
        let err = SplitSet::load_dir(dir.path()).unwrap_err().to_string();
        assert!(err.contains(name) && err.contains("wild"), "{err}");
        std::fs::remove_file(path).unwrap();
    }
    let bad = write(
        dir.path(),
        "bad.toml",
        &(header("b", "test") + &entry("a", H1, None) + &entry("b", "12", None)),
    );
    let err = Split::load(&bad).unwrap_err().to_string();
    assert!(err.contains("corpus[1].hash"), "{err}");
}
