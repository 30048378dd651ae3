//! Where unpacked assets live and how code finds them.
//!
//! The cache is `<root>/wheels/<wheel file>` for downloaded wheels and
//! `<root>/<name>-<version>/<member path>` for unpacked members, each package
//! directory holding a stamp that records which wheel and extract list it was
//! unpacked from. Lookups go through the manifest so a version bump in
//! `assets/registry.toml` is noticed (stale directories are "not set up")
//! instead of silently serving files from the old wheel.

use std::ffi::OsString;
use std::fs;
use std::path::{Path, PathBuf};

use crate::error::AssetError;
use crate::manifest::{Manifest, Package, STAMP_FILE};

/// The manifest's path relative to the project root.
pub const MANIFEST_REL: &str = "assets/registry.toml";
/// The environment variable that overrides the cache location.
pub const CACHE_ENV: &str = "GENTRACK_CACHE";

/// Project root: the nearest ancestor of the current dir holding
/// `assets/registry.toml`, else the source tree this crate was compiled in
/// (`CARGO_MANIFEST_DIR/../../..`: `crates/<layer>/<crate>`), so binaries run from elsewhere still find it.
pub fn project_root() -> Result<PathBuf, AssetError> {
    let cwd = std::env::current_dir()
        .map_err(|e| AssetError::io(".", "reading the current directory", e))?;
    if let Some(dir) = cwd.ancestors().find(|d| d.join(MANIFEST_REL).is_file()) {
        return Ok(dir.to_path_buf());
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(3)
        .map(Path::to_path_buf)
        .unwrap_or_default();
    if built.join(MANIFEST_REL).is_file() {
        return Ok(built);
    }
    Err(AssetError::NoProjectRoot { cwd, built })
}

/// `<project root>/assets/registry.toml`.
pub fn manifest_path() -> Result<PathBuf, AssetError> {
    Ok(project_root()?.join(MANIFEST_REL))
}

/// The asset cache rooted at one directory.
#[derive(Debug, Clone)]
pub struct AssetCache {
    root: PathBuf,
    /// `None`: look packages up in the project manifest when needed.
    manifest: Option<Manifest>,
}

impl AssetCache {
    /// A cache at `root` whose package versions come from the project's
    /// `assets/registry.toml` (read on each lookup; it is small).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        AssetCache {
            root: root.into(),
            manifest: None,
        }
    }

    /// A cache at `root` whose lookups use `manifest` instead of the project's.
    pub fn with_manifest(root: impl Into<PathBuf>, manifest: Manifest) -> Self {
        AssetCache {
            root: root.into(),
            manifest: Some(manifest),
        }
    }

    /// `$GENTRACK_CACHE` if set (and not empty), else `<project root>/.cache/gentrack`.
    pub fn locate() -> Result<AssetCache, AssetError> {
        Self::locate_with(std::env::var_os(CACHE_ENV))
    }

    fn locate_with(env_value: Option<OsString>) -> Result<AssetCache, AssetError> {
        match env_value {
            Some(v) if !v.is_empty() => Ok(AssetCache::new(PathBuf::from(v))),
            _ => Ok(AssetCache::new(
                project_root()?.join(".cache").join("gentrack"),
            )),
        }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Where downloaded wheels are kept.
    pub fn wheels_dir(&self) -> PathBuf {
        self.root.join("wheels")
    }

    /// Where wheels that failed their hash check are moved for inspection.
    pub fn quarantine_dir(&self) -> PathBuf {
        self.root.join("quarantine")
    }

    /// Where `package`'s members are unpacked, whether or not they are yet.
    pub fn package_path(&self, package: &Package) -> PathBuf {
        self.root.join(package.dir_name())
    }

    /// Path of an unpacked member, e.g. `file("holosoma",
    /// "holosoma/data/robots/g1/g1_29dof.urdf")`. Errors name the package and
    /// member, and say to run deploy/setup.sh when it is not unpacked.
    pub fn file(&self, package: &str, member: &str) -> Result<PathBuf, AssetError> {
        self.member(package, member, false)
    }

    /// Path of an unpacked directory member, e.g. a prefix from the extract
    /// list such as `"holosoma/data/motions/g1_29dof/whole_body_tracking/"`.
    pub fn dir(&self, package: &str, member: &str) -> Result<PathBuf, AssetError> {
        self.member(package, member, true)
    }

    /// The unpacked package directory, `<root>/<name>-<version>`.
    pub fn package_dir(&self, package: &str) -> Result<PathBuf, AssetError> {
        let manifest = self.manifest()?;
        let pkg = manifest.require(package)?;
        self.stamped_dir(pkg, "")
    }

    fn member(&self, package: &str, member: &str, want_dir: bool) -> Result<PathBuf, AssetError> {
        let manifest = self.manifest()?;
        let pkg = manifest.require(package)?;
        let covered = if want_dir {
            let prefix = format!("{}/", member.trim_end_matches('/'));
            // Either inside an extracted prefix, or a parent of extracted members.
            pkg.selects(&prefix) || pkg.extract.iter().any(|e| e.starts_with(&prefix))
        } else {
            pkg.selects(member)
        };
        if !covered {
            return Err(AssetError::NotExtracted {
                package: package.to_owned(),
                member: member.to_owned(),
                manifest: manifest.path().to_path_buf(),
            });
        }
        let path = self
            .stamped_dir(pkg, member)?
            .join(member.trim_end_matches('/'));
        let present = if want_dir {
            path.is_dir()
        } else {
            path.is_file()
        };
        if !present {
            return Err(AssetError::NotSetUp {
                package: package.to_owned(),
                member: member.to_owned(),
                path,
            });
        }
        Ok(path)
    }

    /// The package dir, if a stamp shows it was unpacked from the manifest's
    /// current wheel and extract list.
    fn stamped_dir(&self, pkg: &Package, member: &str) -> Result<PathBuf, AssetError> {
        let dir = self.package_path(pkg);
        match Stamp::read(&dir) {
            Some(stamp) if stamp.matches(pkg) => Ok(dir),
            _ => Err(AssetError::NotSetUp {
                package: pkg.name.clone(),
                member: member.to_owned(),
                path: dir,
            }),
        }
    }

    fn manifest(&self) -> Result<std::borrow::Cow<'_, Manifest>, AssetError> {
        match &self.manifest {
            Some(m) => Ok(std::borrow::Cow::Borrowed(m)),
            None => Ok(std::borrow::Cow::Owned(Manifest::load(&manifest_path()?)?)),
        }
    }
}

/// Separates a link from its target on a stamp line; neither may contain it (targets are bare
/// file names and links member paths, which setup never writes with this sequence).
const LINK_ARROW: &str = " -> ";

fn stamp_links(pkg: &Package) -> Vec<(String, String)> {
    pkg.links
        .iter()
        .map(|l| (l.link.clone(), l.target.clone()))
        .collect()
}

/// The link at `path` points at `target` (where links are copies, the copy exists).
fn link_intact(path: &Path, target: &str) -> bool {
    if cfg!(unix) {
        fs::read_link(path).is_ok_and(|t| t == Path::new(target)) && path.is_file()
    } else {
        path.is_file()
    }
}

/// What a package directory was unpacked from, and what it should contain.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Stamp {
    pub sha256: String,
    pub extract: Vec<String>,
    /// Member path and size of every unpacked file.
    pub files: Vec<(String, u64)>,
    /// Links made after unpacking, as (link, target).
    pub links: Vec<(String, String)>,
}

impl Stamp {
    pub fn for_package(pkg: &Package, files: Vec<(String, u64)>) -> Stamp {
        Stamp {
            sha256: pkg.sha256.clone(),
            extract: pkg.extract.clone(),
            files,
            links: stamp_links(pkg),
        }
    }

    pub fn path(dir: &Path) -> PathBuf {
        dir.join(STAMP_FILE)
    }

    pub fn read(dir: &Path) -> Option<Stamp> {
        let text = fs::read_to_string(Self::path(dir)).ok()?;
        let mut stamp = Stamp {
            sha256: String::new(),
            extract: Vec::new(),
            files: Vec::new(),
            links: Vec::new(),
        };
        for line in text.lines() {
            if line.starts_with('#') || line.is_empty() {
                continue;
            }
            let (kind, rest) = line.split_once(' ')?;
            match kind {
                "sha256" => stamp.sha256 = rest.to_owned(),
                "extract" => stamp.extract.push(rest.to_owned()),
                "file" => {
                    let (size, name) = rest.split_once(' ')?;
                    stamp.files.push((name.to_owned(), size.parse().ok()?));
                }
                "link" => {
                    let (link, target) = rest.split_once(LINK_ARROW)?;
                    stamp.links.push((link.to_owned(), target.to_owned()));
                }
                _ => return None,
            }
        }
        Some(stamp)
    }

    pub fn render(&self) -> String {
        let mut out = String::from("# written by gentrack setup; delete to force a re-unpack\n");
        out.push_str(&format!("sha256 {}\n", self.sha256));
        for e in &self.extract {
            out.push_str(&format!("extract {e}\n"));
        }
        for (name, size) in &self.files {
            out.push_str(&format!("file {size} {name}\n"));
        }
        for (link, target) in &self.links {
            out.push_str(&format!("link {link}{LINK_ARROW}{target}\n"));
        }
        out
    }

    /// Unpacked from the package's current wheel with its current extract list and links.
    pub fn matches(&self, pkg: &Package) -> bool {
        self.sha256 == pkg.sha256 && self.extract == pkg.extract && self.links == stamp_links(pkg)
    }

    /// Every recorded file is still present with its recorded size, and every link in place.
    pub fn intact(&self, dir: &Path) -> bool {
        self.files.iter().all(|(name, size)| {
            fs::metadata(dir.join(name)).is_ok_and(|m| m.is_file() && m.len() == *size)
        }) && self
            .links
            .iter()
            .all(|(link, target)| link_intact(&dir.join(link), target))
    }

    pub fn bytes(&self) -> u64 {
        self.files.iter().map(|(_, s)| s).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest() -> Manifest {
        Manifest::parse(
            r#"
[[package]]
name = "demo-pkg"
version = "1.2.0"
wheel = "demo_pkg-1.2.0-py3-none-any.whl"
sha256 = "0000000000000000000000000000000000000000000000000000000000000000"
extract = ["demo_pkg/data/", "demo_pkg/robot.xml"]
"#,
            Path::new("test/registry.toml"),
        )
        .unwrap()
    }

    fn stamped_cache() -> (tempfile::TempDir, AssetCache) {
        let dir = tempfile::tempdir().unwrap();
        let m = manifest();
        let pkg_dir = dir.path().join("demo-pkg-1.2.0");
        fs::create_dir_all(pkg_dir.join("demo_pkg/data/clips")).unwrap();
        fs::write(pkg_dir.join("demo_pkg/robot.xml"), "<mujoco/>").unwrap();
        fs::write(pkg_dir.join("demo_pkg/data/clips/a.npz"), "x").unwrap();
        let stamp = Stamp::for_package(
            m.package("demo-pkg").unwrap(),
            vec![
                ("demo_pkg/robot.xml".into(), 9),
                ("demo_pkg/data/clips/a.npz".into(), 1),
            ],
        );
        fs::write(Stamp::path(&pkg_dir), stamp.render()).unwrap();
        let cache = AssetCache::with_manifest(dir.path(), m);
        (dir, cache)
    }

    #[test]
    fn file_resolves_unpacked_members() {
        let (dir, cache) = stamped_cache();
        let base = dir.path().join("demo-pkg-1.2.0");
        assert_eq!(
            cache.file("demo-pkg", "demo_pkg/robot.xml").unwrap(),
            base.join("demo_pkg/robot.xml")
        );
        assert_eq!(
            cache.file("demo-pkg", "demo_pkg/data/clips/a.npz").unwrap(),
            base.join("demo_pkg/data/clips/a.npz")
        );
        assert_eq!(
            cache.dir("demo-pkg", "demo_pkg/data/").unwrap(),
            base.join("demo_pkg/data")
        );
        assert_eq!(
            cache.dir("demo-pkg", "demo_pkg/data/clips").unwrap(),
            base.join("demo_pkg/data/clips")
        );
        assert_eq!(cache.package_dir("demo-pkg").unwrap(), base);
    }

    #[test]
    fn absent_member_says_run_setup() {
        let (_dir, cache) = stamped_cache();
        let err = cache
            .file("demo-pkg", "demo_pkg/data/clips/b.npz")
            .unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, AssetError::NotSetUp { .. }));
        assert!(
            msg.contains("demo-pkg") && msg.contains("demo_pkg/data/clips/b.npz"),
            "{msg}"
        );
        assert!(msg.contains("run deploy/setup.sh"), "{msg}");
    }

    #[test]
    fn unstamped_or_stale_package_says_run_setup() {
        let dir = tempfile::tempdir().unwrap();
        let cache = AssetCache::with_manifest(dir.path(), manifest());
        let err = cache.file("demo-pkg", "demo_pkg/robot.xml").unwrap_err();
        assert!(err.to_string().contains("run deploy/setup.sh"), "{err}");
        assert!(
            cache
                .package_dir("demo-pkg")
                .unwrap_err()
                .to_string()
                .contains("run deploy/setup.sh")
        );

        // Files unpacked from another wheel (a version bump in the manifest
        // keeps the dir name only if the version stayed; the sha is what counts).
        let (tmp, _) = stamped_cache();
        let text = fs::read_to_string(tmp.path().join("demo-pkg-1.2.0").join(STAMP_FILE)).unwrap();
        fs::write(
            tmp.path().join("demo-pkg-1.2.0").join(STAMP_FILE),
            text.replace("sha256 0000", "sha256 1111"),
        )
        .unwrap();
        let cache = AssetCache::with_manifest(tmp.path(), manifest());
        assert!(matches!(
            cache.file("demo-pkg", "demo_pkg/robot.xml"),
            Err(AssetError::NotSetUp { .. })
        ));
    }

    #[test]
    fn members_outside_the_extract_list_and_unknown_packages_are_refused() {
        let (_dir, cache) = stamped_cache();
        let err = cache.file("demo-pkg", "demo_pkg/__init__.py").unwrap_err();
        assert!(matches!(err, AssetError::NotExtracted { .. }));
        assert!(err.to_string().contains("test/registry.toml"), "{err}");
        let err = cache.file("nope", "x").unwrap_err();
        assert!(matches!(err, AssetError::UnknownPackage { .. }));
        assert!(err.to_string().contains("'nope'"));
    }

    #[test]
    fn stamp_round_trips_and_checks_files() {
        let (dir, cache) = stamped_cache();
        let pkg_dir = dir.path().join("demo-pkg-1.2.0");
        let stamp = Stamp::read(&pkg_dir).unwrap();
        assert!(stamp.matches(cache.manifest().unwrap().package("demo-pkg").unwrap()));
        assert!(stamp.intact(&pkg_dir));
        assert_eq!(stamp.bytes(), 10);
        fs::write(pkg_dir.join("demo_pkg/robot.xml"), "<mujoco></mujoco>").unwrap();
        assert!(!stamp.intact(&pkg_dir));
    }

    #[test]
    fn locate_prefers_the_environment_variable() {
        let cache = AssetCache::locate_with(Some("/somewhere/cache".into())).unwrap();
        assert_eq!(cache.root(), Path::new("/somewhere/cache"));
        let cache = AssetCache::locate_with(Some("".into())).unwrap();
        assert!(cache.root().ends_with(".cache/gentrack"));
        let cache = AssetCache::locate_with(None).unwrap();
        assert_eq!(
            cache.root(),
            project_root().unwrap().join(".cache/gentrack")
        );
    }

    #[test]
    fn project_root_holds_the_manifest() {
        let root = project_root().unwrap();
        assert!(root.join(MANIFEST_REL).is_file());
        assert_eq!(manifest_path().unwrap(), root.join(MANIFEST_REL));
    }
}
