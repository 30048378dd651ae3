use super::solver::Constraints;
use super::*;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
    fn vec(&mut self) -> Vector3<f64> {
        Vector3::new(self.next(), self.next(), self.next())
    }
}

/// A branching tree of 7 bodies with random axes, offsets and inertias.
fn random_tree(rng: &mut Lcg) -> Tree {
    let parents = [None, Some(0), Some(1), Some(0), Some(3), Some(4), Some(1)];
    let bodies = parents
        .iter()
        .map(|&parent| {
            let a = rng.vec();
            let l = Matrix3::from_fn(|_, _| rng.next());
            Body {
                parent,
                joint_origin: Isometry3::new(rng.vec() * 0.3, rng.vec()),
                axis: Unit::new_normalize(a),
                mass: 0.5 + rng.next().abs() * 3.0,
                com: Point3::from(rng.vec() * 0.1),
                inertia: l * l.transpose() * 0.02 + Matrix3::identity() * 1e-3,
                armature: 0.01 * rng.next().abs(),
            }
        })
        .collect();
    Tree::new(bodies).unwrap()
}

fn random_state(rng: &mut Lcg, tree: &Tree) -> (Isometry3<f64>, Vec<f64>, Vec<f64>) {
    let root = Isometry3::new(rng.vec(), rng.vec() * 2.0);
    let q = (1..tree.bodies().len()).map(|_| rng.next() * 2.0).collect();
    let v = (0..tree.ndofs()).map(|_| rng.next() * 2.0).collect();
    (root, q, v)
}

/// Poses after moving along `v` for `h` seconds (root: world twist at its origin).
fn advance(
    tree: &Tree,
    root: &Isometry3<f64>,
    q: &[f64],
    v: &[f64],
    h: f64,
) -> (Isometry3<f64>, Vec<f64>) {
    let w = Vector3::new(v[0], v[1], v[2]) * h;
    let r = Isometry3::from_parts(
        (root.translation.vector + Vector3::new(v[3], v[4], v[5]) * h).into(),
        UnitQuaternion::from_scaled_axis(w) * root.rotation,
    );
    let q = q
        .iter()
        .enumerate()
        .map(|(i, qi)| qi + v[6 + i] * h)
        .collect();
    let _ = tree;
    (r, q)
}

/// Kinetic energy from finite-differenced body poses, independent of the mass matrix.
fn kinetic_energy_fd(tree: &Tree, root: &Isometry3<f64>, q: &[f64], v: &[f64]) -> f64 {
    let h = 1e-6;
    let mut d = Dynamics::new(tree);
    let zero = vec![0.0; tree.ndofs()];
    let (r1, q1) = advance(tree, root, q, v, -h);
    let (r2, q2) = advance(tree, root, q, v, h);
    d.update(tree, &r1, &q1, &zero, &Vector3::zeros());
    let before = d.poses.clone();
    d.update(tree, &r2, &q2, &zero, &Vector3::zeros());
    let after = d.poses.clone();
    let mut e = 0.0;
    for (i, b) in tree.bodies().iter().enumerate() {
        let c1 = before[i] * b.com;
        let c2 = after[i] * b.com;
        let vc = (c2 - c1) / (2.0 * h);
        let dr = after[i].rotation * before[i].rotation.inverse();
        let w = dr.scaled_axis() / (2.0 * h);
        let mid = before[i].rotation.to_rotation_matrix();
        let iw = mid.matrix() * b.inertia * mid.matrix().transpose();
        e += 0.5 * b.mass * vc.norm_squared() + 0.5 * w.dot(&(iw * w));
        // The rotor spins with its joint speed.
        if i > 0 {
            e += 0.5 * b.armature * v[Tree::dof(i)].powi(2);
        }
    }
    e
}

#[test]
fn mass_matrix_gives_the_kinetic_energy_of_finite_differenced_motion() {
    let mut rng = Lcg(7);
    for _ in 0..5 {
        let tree = random_tree(&mut rng);
        let (root, q, v) = random_state(&mut rng, &tree);
        let mut d = Dynamics::new(&tree);
        d.update(&tree, &root, &q, &v, &Vector3::zeros());
        let n = tree.ndofs();
        let mut e = 0.0;
        for i in 0..n {
            for j in 0..n {
                e += 0.5 * v[i] * d.mass(i, j) * v[j];
            }
        }
        let want = kinetic_energy_fd(&tree, &root, &q, &v);
        assert!((e - want).abs() < 1e-6 * want.max(1.0), "{e} vs {want}");
    }
}

#[test]
fn static_bias_is_the_gradient_of_potential_energy() {
    let mut rng = Lcg(11);
    let tree = random_tree(&mut rng);
    let (root, q, _) = random_state(&mut rng, &tree);
    let g = Vector3::new(0.0, 0.0, -9.81);
    let zero = vec![0.0; tree.ndofs()];
    let mut d = Dynamics::new(&tree);
    let potential = |d: &mut Dynamics, r: &Isometry3<f64>, q: &[f64]| {
        d.update(&tree, r, q, &zero, &g);
        tree.bodies()
            .iter()
            .enumerate()
            .map(|(i, b)| -b.mass * g.dot(&(d.poses[i] * b.com).coords))
            .sum::<f64>()
    };
    d.update(&tree, &root, &q, &zero, &g);
    let bias = d.bias.clone();
    let h = 1e-6;
    for dof in 0..tree.ndofs() {
        let mut dir = vec![0.0; tree.ndofs()];
        dir[dof] = 1.0;
        let (r1, q1) = advance(&tree, &root, &q, &dir, -h);
        let (r2, q2) = advance(&tree, &root, &q, &dir, h);
        let grad = (potential(&mut d, &r2, &q2) - potential(&mut d, &r1, &q1)) / (2.0 * h);
        assert!(
            (bias[dof] - grad).abs() < 1e-5,
            "dof {dof}: {} vs {grad}",
            bias[dof]
        );
    }
}

#[test]
fn velocity_bias_does_no_work_beyond_the_mass_matrix_rate() {
    // Without forces M vdot = -C conserves kinetic energy: v.C = v.(Mdot v)/2.
    let mut rng = Lcg(13);
    for _ in 0..5 {
        let tree = random_tree(&mut rng);
        let (root, q, v) = random_state(&mut rng, &tree);
        let n = tree.ndofs();
        let mut d = Dynamics::new(&tree);
        let h = 1e-6;
        let quad = |d: &mut Dynamics, r: &Isometry3<f64>, q: &[f64]| {
            d.update(&tree, r, q, &v, &Vector3::zeros());
            (0..n)
                .flat_map(|i| (0..n).map(move |j| (i, j)))
                .map(|(i, j)| v[i] * d.mass(i, j) * v[j])
                .sum::<f64>()
        };
        let (r1, q1) = advance(&tree, &root, &q, &v, -h);
        let (r2, q2) = advance(&tree, &root, &q, &v, h);
        let mdot = (quad(&mut d, &r2, &q2) - quad(&mut d, &r1, &q1)) / (2.0 * h);
        d.update(&tree, &root, &q, &v, &Vector3::zeros());
        let vc: f64 = v.iter().zip(&d.bias).map(|(a, b)| a * b).sum();
        assert!(
            (vc - 0.5 * mdot).abs() < 1e-4 * (1.0 + vc.abs()),
            "{vc} vs {}",
            0.5 * mdot
        );
    }
}

#[test]
fn cholesky_solves_the_mass_matrix() {
    let mut rng = Lcg(17);
    let tree = random_tree(&mut rng);
    let (root, q, v) = random_state(&mut rng, &tree);
    let mut d = Dynamics::new(&tree);
    d.update(&tree, &root, &q, &v, &Vector3::zeros());
    let n = tree.ndofs();
    let m: Vec<f64> = (0..n * n).map(|k| d.mass(k / n, k % n)).collect();
    d.factor().unwrap();
    let b: Vec<f64> = (0..n).map(|_| rng.next()).collect();
    let mut x = b.clone();
    d.solve(&mut x);
    for i in 0..n {
        let mx: f64 = (0..n).map(|j| m[i * n + j] * x[j]).sum();
        assert!((mx - b[i]).abs() < 1e-9, "row {i}");
    }
}

/// One free body resting on four corner contacts of a plane.
fn box_tree() -> Tree {
    Tree::new(vec![Body {
        parent: None,
        joint_origin: Isometry3::identity(),
        axis: Vector3::x_axis(),
        mass: 2.0,
        com: Point3::origin(),
        inertia: Matrix3::identity() * 0.02,
        armature: 0.0,
    }])
    .unwrap()
}

fn corner_contacts(tree: &Tree, d: &Dynamics, c: &mut Constraints, mu: f64) {
    c.clear();
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let x = d.poses[0] * Point3::new(0.1 * sx, 0.1 * sy, -0.05);
        let row = c.add_contact(tree.path(0), 0.0, mu, [0.0; 3]);
        for (k, dir) in [Vector3::z(), Vector3::x(), Vector3::y()]
            .iter()
            .enumerate()
        {
            let w = Dynamics::point_wrench(&x.coords, dir);
            let jac = c.jacobian_mut(row + k);
            for (&dof, j) in tree.path(0).iter().zip(jac.iter_mut()) {
                *j = dot6(&w, &d.subspace[dof]);
            }
        }
    }
}

/// One step of the box from velocity `v` resting on its corners: the unconstrained update, then
/// the contacts. Returns the new velocity and the solved rows.
fn box_step(v: &[f64]) -> (Vec<f64>, Constraints) {
    let tree = box_tree();
    let g = Vector3::new(0.0, 0.0, -9.81);
    let mut d = Dynamics::new(&tree);
    let mut c = Constraints::new(6);
    let root = Isometry3::translation(0.0, 0.0, 0.05);
    let mut v = v.to_vec();
    d.update(&tree, &root, &[], &v, &g);
    d.factor().unwrap();
    let mut acc = d.bias.iter().map(|b| -b * BOX_DT).collect::<Vec<_>>();
    d.solve(&mut acc);
    for (vi, a) in v.iter_mut().zip(&acc) {
        *vi += a;
    }
    corner_contacts(&tree, &d, &mut c, 0.5);
    c.solve(&d, &mut v, 200, 1e-12);
    (v, c)
}

const BOX_DT: f64 = 0.005;

#[test]
fn contacts_carry_the_weight_and_friction_stops_at_mu_g() {
    // At rest: the normal impulses sum to m g dt and nothing moves.
    let (v, c) = box_step(&[0.0; 6]);
    let support: f64 = (0..4).map(|k| c.impulse(3 * k)).sum();
    assert!((support - 2.0 * 9.81 * BOX_DT).abs() < 1e-9, "{support}");
    assert!(v.iter().all(|x| x.abs() < 1e-9), "{v:?}");
    // Sliding at 1 m/s along x: friction decelerates it by mu g per second.
    let (v, _) = box_step(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
    assert!((v[3] - (1.0 - 0.5 * 9.81 * BOX_DT)).abs() < 1e-6, "{v:?}");
    assert!(v[5].abs() < 1e-9 && v[4].abs() < 1e-9, "{v:?}");
}

#[test]
fn sparse_rows_solve_the_complementarity_problem_of_the_dense_system() {
    let mut rng = Lcg(23);
    let tree = random_tree(&mut rng);
    let (root, q, v0) = random_state(&mut rng, &tree);
    let n = tree.ndofs();
    let mut d = Dynamics::new(&tree);
    d.update(&tree, &root, &q, &v0, &Vector3::zeros());
    let mass: Vec<f64> = (0..n * n).map(|k| d.mass(k / n, k % n)).collect();
    d.factor().unwrap();
    // Point rows on every body, with targets that make some of them active.
    let mut c = Constraints::new(n);
    let mut rows = Vec::new();
    for b in 0..tree.bodies().len() {
        let x = d.poses[b] * Point3::from(rng.vec() * 0.1);
        let dir = Unit::new_normalize(rng.vec()).into_inner();
        let w = Dynamics::point_wrench(&x.coords, &dir);
        let mut dense = vec![0.0; n];
        for &dof in tree.path(b) {
            dense[dof] = dot6(&w, &d.subspace[dof]);
        }
        let target = rng.next();
        let r = c.add_unilateral(tree.path(b), target, 0.0);
        for (j, &dof) in c.jacobian_mut(r).iter_mut().zip(tree.path(b)) {
            *j = dense[dof];
        }
        rows.push((dense, target));
    }
    let mut v = v0.clone();
    c.solve(&d, &mut v, 10_000, 1e-13);
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    // M (v - v0) = sum J_r^T lambda_r, checked against the matrix before factoring.
    let mut impulse = vec![0.0; n];
    for (r, (jr, _)) in rows.iter().enumerate() {
        for (i, j) in jr.iter().enumerate() {
            impulse[i] += j * c.impulse(r);
        }
    }
    for i in 0..n {
        let mdv: f64 = (0..n).map(|k| mass[i * n + k] * (v[k] - v0[k])).sum();
        assert!(
            (mdv - impulse[i]).abs() < 1e-8,
            "dof {i}: {mdv} vs {}",
            impulse[i]
        );
    }
    let mut active = 0;
    for (r, (jr, target)) in rows.iter().enumerate() {
        let w = dot(jr, &v);
        assert!(w >= target - 1e-8, "row {r}: {w} < {target}");
        assert!(c.impulse(r) >= 0.0);
        if c.impulse(r) > 1e-9 {
            active += 1;
            assert!(
                (w - target).abs() < 1e-7,
                "row {r} pushes but is not at its target"
            );
        }
    }
    assert!(active > 0, "the test should exercise active rows");
}

/// Total linear and angular momentum (about the world origin) from the body velocities.
fn momentum(tree: &Tree, d: &Dynamics) -> (Vector3<f64>, Vector3<f64>) {
    let mut p = Vector3::zeros();
    let mut l = Vector3::zeros();
    for (i, b) in tree.bodies().iter().enumerate() {
        let c = (d.poses[i] * b.com).coords;
        let (w, vo) = split(&d.velocity[i]);
        let vc = vo + w.cross(&c);
        let r = d.poses[i].rotation.to_rotation_matrix();
        let ic = r.matrix() * b.inertia * r.matrix().transpose();
        p += b.mass * vc;
        l += ic * w + c.cross(&(b.mass * vc));
    }
    (p, l)
}

#[test]
fn free_flight_conserves_momentum_and_energy() {
    // Without armature the tree is a closed system: linear and angular momentum are constant,
    // which checks every component of the velocity bias (the energy test only checks v . C).
    let mut rng = Lcg(29);
    let mut tree = random_tree(&mut rng);
    for b in tree.bodies.iter_mut() {
        b.armature = 0.0;
    }
    let (root, q, v) = random_state(&mut rng, &tree);
    let n = tree.ndofs();
    let zero_g = Vector3::zeros();
    let mut d = Dynamics::new(&tree);
    let accel = |d: &mut Dynamics, r: &Isometry3<f64>, q: &[f64], v: &[f64]| {
        d.update(&tree, r, q, v, &zero_g);
        let mut a: Vec<f64> = d.bias.iter().map(|b| -b).collect();
        d.factor().unwrap();
        d.solve(&mut a);
        a
    };
    // RK4 on (pose, q, v); the root pose advances along its twist.
    let h = 1e-4;
    let (mut r, mut q, mut v) = (root, q, v);
    d.kinematics(&tree, &r, &q, &v);
    let (p0, l0) = momentum(&tree, &d);
    let e0 = kinetic_energy_fd(&tree, &r, &q, &v);
    for _ in 0..1000 {
        let k1 = accel(&mut d, &r, &q, &v);
        let step =
            |s: f64, k: &[f64]| -> Vec<f64> { v.iter().zip(k).map(|(a, b)| a + s * b).collect() };
        let v2 = step(0.5 * h, &k1);
        let (r2, q2) = advance(&tree, &r, &q, &v2, 0.5 * h);
        let k2 = accel(&mut d, &r2, &q2, &v2);
        let v3 = step(0.5 * h, &k2);
        let (r3, q3) = advance(&tree, &r, &q, &v3, 0.5 * h);
        let k3 = accel(&mut d, &r3, &q3, &v3);
        let v4 = step(h, &k3);
        let (r4, q4) = advance(&tree, &r, &q, &v4, h);
        let k4 = accel(&mut d, &r4, &q4, &v4);
        let vel: Vec<f64> = (0..n)
            .map(|i| (v[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]) / 6.0)
            .collect();
        let (rn, qn) = advance(&tree, &r, &q, &vel, h);
        v = (0..n)
            .map(|i| v[i] + h * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) / 6.0)
            .collect();
        r = rn;
        q = qn;
    }
    d.kinematics(&tree, &r, &q, &v);
    let (p1, l1) = momentum(&tree, &d);
    let e1 = kinetic_energy_fd(&tree, &r, &q, &v);
    assert!(
        (p1 - p0).norm() < 1e-4 * (1.0 + p0.norm()),
        "linear {p0} -> {p1}"
    );
    assert!(
        (l1 - l0).norm() < 1e-4 * (1.0 + l0.norm()),
        "angular {l0} -> {l1}"
    );
    assert!((e1 - e0).abs() < 1e-4 * e0, "energy {e0} -> {e1}");
}
