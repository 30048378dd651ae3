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
fn corpus_entries_are_test_only_and_checked_like_the_others() {
    let dir = tempfile::tempdir().unwrap();
    let entry = |id: &str, hash: &str| {
        format!("[[corpus]]\nid = \"{id}\"\nframes = 90\nhash = \"{hash}\"\n")
    };
    let wild = write(
        dir.path(),
        "wild.toml",
        &("name = \"wild\"\nrole = \"test\"\n".to_string() + &entry("procedural/0/000001", H1)),
    );
    let split = Split::load(&wild).unwrap();
    assert_eq!(split.corpus.len(), 1);
    assert_eq!(split.ids().collect::<Vec<_>>(), ["procedural/0/000001"]);
    let train = write(
        dir.path(),
        "train.toml",
        &("name = \"t\"\nrole = \"train\"\n".to_string() + &entry("procedural/0/000001", H1)),
    );
    let err = Split::load(&train).unwrap_err().to_string();
    assert!(
        err.contains("train.toml") && err.contains("corpus[0]"),
        "{err}"
    );
    let bad = write(
        dir.path(),
        "bad.toml",
        &("name = \"b\"\nrole = \"test\"\n".to_string() + &entry("a", H1) + &entry("b", "12")),
    );
    let err = Split::load(&bad).unwrap_err().to_string();
    assert!(err.contains("corpus[1].hash"), "{err}");
}
