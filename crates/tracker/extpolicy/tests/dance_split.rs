//! The dance held out as the external policy's evaluation split: the manifest's hash is the hash of
//! the reference baked into the registry's policy, so the split cannot drift from the ONNX file.

use gentrack_extpolicy::{DANCE_MEMBER, ExternalPolicy, PACKAGE, sim2sim};
use gentrack_robot::{Kinematics, Model};
use gentrack_splits::{Role, SplitSet};

#[test]
fn the_dance_split_holds_the_hash_of_the_policys_reference() {
    let policy = ExternalPolicy::load_dance().unwrap();
    let model = Model::load_g1().unwrap();
    let clip = sim2sim::reference_clip(&Kinematics::new(&model), &policy.reference);
    let hash = gentrack_library::content_hash(&clip);
    let set = SplitSet::committed().unwrap();
    let split = set.get("dance").unwrap();
    assert_eq!(split.role, Role::Test);
    let dance = &split.externals[0];
    assert_eq!(
        (dance.package.as_str(), dance.member.as_str()),
        (PACKAGE, DANCE_MEMBER)
    );
    assert_eq!(dance.frames, clip.frames());
    assert_eq!(dance.hash, hash, "the baked reference changed");
}
