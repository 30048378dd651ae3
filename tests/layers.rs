//! The workspace's layering: every crate sits in `crates/<layer>/<crate>` (the wire contract in
//! `proto/`, the service binaries in `services/`, the `gentrack` binary at the root), and a crate
//! may depend (normally, for its build script or for its tests) only on crates of its own layer or
//! of a layer before it; `tracker` and `generator` share a rank and may not depend on each other.
//! Read from `cargo metadata`, so a new dependency that breaks the order fails here, naming it.

use std::collections::BTreeMap;
use std::path::Path;

/// The layers in order; equal ranks are siblings.
const LAYERS: &[(&str, u32)] = &[
    ("base", 0),
    ("robot", 1),
    ("motion", 2),
    ("sim", 3),
    ("tracker", 4),
    ("generator", 4),
    ("evaluation", 5),
    ("wire", 6),
    ("set", 7),
    ("report", 8),
    ("services", 9),
    ("binary", 10),
];

fn rank(layer: &str) -> u32 {
    LAYERS
        .iter()
        .find(|(l, _)| *l == layer)
        .map(|(_, r)| *r)
        .unwrap_or_else(|| panic!("`{layer}` is not a layer of ARCHITECTURE.md"))
}

/// The layer a package's manifest places it in.
fn layer_of(root: &Path, manifest: &Path) -> String {
    let rel = manifest
        .strip_prefix(root)
        .unwrap_or_else(|_| panic!("{} is outside the workspace", manifest.display()));
    let parts: Vec<&str> = rel
        .iter()
        .map(|p| p.to_str().expect("utf-8 path"))
        .collect();
    match parts[..] {
        ["Cargo.toml"] => "binary".into(),
        ["proto", "Cargo.toml"] => "wire".into(),
        ["services", _, "Cargo.toml"] => "services".into(),
        ["crates", layer, _, "Cargo.toml"] => layer.into(),
        _ => panic!(
            "{}: a crate belongs in crates/<layer>/<crate> (or proto/, services/)",
            rel.display()
        ),
    }
}

/// `cargo metadata` of the workspace, without its dependencies.
fn workspace_metadata(root: &Path) -> serde_json::Value {
    let out = std::process::Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root)
        .output()
        .expect("running cargo metadata");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("metadata JSON")
}

#[test]
fn no_crate_depends_on_a_later_layer_or_a_sibling() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let meta = workspace_metadata(root);
    let packages = meta["packages"].as_array().expect("packages");
    let layers: BTreeMap<String, String> = packages
        .iter()
        .map(|p| {
            let manifest = Path::new(p["manifest_path"].as_str().expect("manifest_path"));
            (
                p["name"].as_str().expect("name").to_owned(),
                layer_of(root, manifest),
            )
        })
        .collect();
    for layer in layers.values() {
        rank(layer);
    }
    let mut wrong = Vec::new();
    for p in packages {
        let name = p["name"].as_str().expect("name");
        let own = &layers[name];
        for dep in p["dependencies"].as_array().expect("dependencies") {
            let dep_name = dep["name"].as_str().expect("dependency name");
            let Some(theirs) = layers.get(dep_name) else {
                continue; // not a workspace crate
            };
            let (a, b) = (rank(own), rank(theirs));
            if b > a || (a == b && own != theirs) {
                wrong.push(format!("{name} ({own}) -> {dep_name} ({theirs})"));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "dependencies against the layer order of ARCHITECTURE.md:\n{}",
        wrong.join("\n")
    );
    // The order has teeth: the workspace has crates in every layer it names.
    for (layer, _) in LAYERS {
        assert!(
            layers.values().any(|l| l == layer),
            "no crate in layer `{layer}`"
        );
    }
}

/// Cargo unifies features over the packages a command selects, so `cargo run` of the root
/// package alone (set-up, the README's `cargo run -- ...`) and `cargo build --workspace` (launch,
/// the tests) would compile tract, candle and their dependencies once each: zenoh's dependencies
/// turn on features the binary's own graph does not. With every member a default member and
/// `default-run` naming the binary, a plain `cargo run` selects the workspace and shares its build.
#[test]
fn every_member_is_a_default_member_so_one_feature_set_serves_run_build_and_test() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let meta = workspace_metadata(root);
    let ids = |key: &str| -> Vec<String> {
        let mut v: Vec<String> = meta[key]
            .as_array()
            .unwrap_or_else(|| panic!("cargo metadata has no `{key}`"))
            .iter()
            .map(|id| id.as_str().expect("package id").to_owned())
            .collect();
        v.sort();
        v
    };
    let (members, defaults) = (ids("workspace_members"), ids("workspace_default_members"));
    let missing: Vec<&str> = members
        .iter()
        .filter(|m| !defaults.contains(m))
        .map(|id| id.rsplit('#').next().unwrap_or(id))
        .collect();
    assert!(
        missing.is_empty(),
        "Cargo.toml [workspace] default-members leaves out {missing:?}: `cargo run` would build \
         the heavy dependencies with another feature set than `cargo build --workspace`"
    );
    let binary = meta["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .find(|p| p["manifest_path"].as_str() == root.join("Cargo.toml").to_str())
        .expect("the root package");
    assert_eq!(
        binary["default_run"].as_str(),
        Some("gentrack"),
        "Cargo.toml [package] default-run must name `gentrack`, or a plain `cargo run` is ambiguous"
    );
}
