//! The loaded URDF against the constants table and the published facts about the G1.

use gentrack_robot::constants::{
    JOINTS, NUM_BODIES, PELVIS_HEIGHT_DEFAULT_POSE, PELVIS_HEIGHT_ZERO_POSE, TOTAL_MASS_KG,
    default_pose,
};
use gentrack_robot::{Kinematics, Model, Shape};
use nalgebra::{Isometry3, Vector3};

#[test]
fn urdf_limits_and_axes_agree_with_the_table() {
    let model = Model::load_g1().unwrap();
    for (joint, spec) in model.joints.iter().zip(JOINTS.iter()) {
        assert_eq!(joint.name, spec.name);
        // The table rounds to the published 5 significant digits; the URDF carries more.
        assert!(
            (joint.lower - spec.lower).abs() < 1e-5,
            "{} lower {} vs {}",
            spec.name,
            joint.lower,
            spec.lower
        );
        assert!(
            (joint.upper - spec.upper).abs() < 1e-5,
            "{} upper {} vs {}",
            spec.name,
            joint.upper,
            spec.upper
        );
        assert!(
            (joint.effort - spec.motor.effort()).abs() < 1e-9,
            "{} effort {}",
            spec.name,
            joint.effort
        );
        assert!(
            (joint.velocity - spec.motor.velocity()).abs() < 1e-9,
            "{} velocity {}",
            spec.name,
            joint.velocity
        );
        assert!(
            (joint.axis.into_inner() - Vector3::from(spec.axis.unit())).norm() < 1e-9,
            "{} axis",
            spec.name
        );
    }
}

#[test]
fn mass_and_standing_heights_match_the_published_numbers() {
    let model = Model::load_g1().unwrap();
    assert!(
        (model.mass() - TOTAL_MASS_KG).abs() < 0.01,
        "mass {}",
        model.mass()
    );
    let kin = Kinematics::new(&model);
    // Lowest point of the soles: the foot contact frames sit on the sole.
    let sole_height = |q: &[f64; 29]| {
        let poses = kin.body_poses(&Isometry3::identity(), q);
        let l = kin.frame_pose("left_foot_contact_point", &poses).unwrap();
        let r = kin.frame_pose("right_foot_contact_point", &poses).unwrap();
        l.translation.z.min(r.translation.z)
    };
    let zero = -sole_height(&[0.0; 29]);
    let bent = -sole_height(&default_pose());
    assert!(
        (zero - PELVIS_HEIGHT_ZERO_POSE).abs() < 0.02,
        "zero-pose pelvis height {zero}"
    );
    assert!(
        (bent - PELVIS_HEIGHT_DEFAULT_POSE).abs() < 0.02,
        "default-pose pelvis height {bent}"
    );
}

#[test]
fn every_body_has_mass_and_the_collisions_are_primitive() {
    let model = Model::load_g1().unwrap();
    assert_eq!(model.bodies.len(), NUM_BODIES);
    assert_eq!(
        model.frames.len(),
        12,
        "fixed links merged: {:?}",
        model.frames.iter().map(|f| &f.name).collect::<Vec<_>>()
    );
    let mut cylinders = 0;
    let mut spheres = 0;
    for body in &model.bodies {
        assert!(body.inertial.mass > 0.0, "{} has no mass", body.name);
        let eig = body.inertial.inertia.symmetric_eigenvalues();
        assert!(
            eig.iter().all(|&e| e > 0.0),
            "{} inertia not positive definite",
            body.name
        );
        for c in &body.colliders {
            match c.shape {
                Shape::Cylinder { .. } => cylinders += 1,
                Shape::Sphere { .. } => spheres += 1,
                _ => {}
            }
        }
    }
    assert_eq!((cylinders, spheres), (28, 1));
}

#[test]
fn a_urdf_with_a_missing_link_is_refused_by_name() {
    let dir = std::env::temp_dir().join(format!("gentrack-robot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("broken.urdf");
    std::fs::write(
        &path,
        r#"<robot name="r"><link name="a"/><joint name="j" type="revolute"><parent link="a"/><child link="ghost"/><axis xyz="0 1 0"/><limit lower="0" upper="1" effort="1" velocity="1"/></joint></robot>"#,
    )
    .unwrap();
    let err = Model::from_urdf(&path).unwrap_err().to_string();
    assert!(
        err.contains("broken.urdf") && err.contains("ghost"),
        "{err}"
    );
}

#[test]
fn the_soles_are_the_lowest_collision_geometry_when_standing() {
    let model = Model::load_g1().unwrap();
    let kin = Kinematics::new(&model);
    let poses = kin.body_poses(
        &Isometry3::translation(0.0, 0.0, PELVIS_HEIGHT_DEFAULT_POSE),
        &default_pose(),
    );
    let lowest = model.lowest_collider_z(&poses);
    // Standing knees-bent at the published pelvis height puts the feet on the floor (within 2 cm).
    assert!(lowest.abs() < 0.02, "lowest collider at {lowest} m");
    let feet: f64 = gentrack_robot::constants::FOOT_BODIES
        .iter()
        .flat_map(|&b| {
            model.bodies[b]
                .colliders
                .iter()
                .map(move |c| c.lowest_z(&(poses[b] * c.origin)))
        })
        .fold(f64::INFINITY, f64::min);
    assert!(
        (feet - lowest).abs() < 1e-12,
        "a foot collider is the lowest: {feet} vs {lowest}"
    );
}
