//! Reduced-coordinate dynamics of a floating-base tree of revolute joints, in f64.
//!
//! Why this exists: rapier's multibody (the only rapier joint model that holds the G1's limits)
//! rebuilds a dense mass matrix as a sum of per-link `J^T M J` products on every substep, which
//! made it 12x slower than MuJoCo on the G1. Expressed in world-frame spatial vectors the same
//! matrix costs a few thousand flops: every body's spatial inertia is taken about the world origin,
//! so a subtree's composite inertia is a plain sum, and `M[i][j] = S_j . (I^c_i S_i)` for each
//! joint `j` on the path above joint `i` (Featherstone's composite-rigid-body algorithm without any
//! frame transforms). The bias (gravity, Coriolis, centrifugal) comes from recursive Newton-Euler in
//! the same frame, and a dense Cholesky of the 35 x 35 matrix is a few microseconds.
//!
//! Conventions: generalized velocity `v = [omega (3), v_root (3), qd (n)]` where `omega` is the
//! root's world angular velocity and `v_root` the world velocity of the root body's origin (so the
//! root position integrates as `p += dt v_root`). Spatial motion vectors are `(omega, v_O)`, with
//! `v_O` the velocity of the body point at the world origin; forces are `(moment about O, force)`.
//!
//! [`solver`] holds the constraint rows (contacts with Coulomb friction, joint limits) and the
//! projected Gauss-Seidel that solves them on top of [`Dynamics`].

pub mod solver;

use nalgebra::{Isometry3, Matrix3, Point3, Unit, UnitQuaternion, Vector3};

/// Spatial vector: angular part first.
pub type Spatial = [f64; 6];

#[inline]
fn dot6(a: &Spatial, b: &Spatial) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3] + a[4] * b[4] + a[5] * b[5]
}

#[inline]
fn split(s: &Spatial) -> (Vector3<f64>, Vector3<f64>) {
    (
        Vector3::new(s[0], s[1], s[2]),
        Vector3::new(s[3], s[4], s[5]),
    )
}

#[inline]
fn join(a: &Vector3<f64>, b: &Vector3<f64>) -> Spatial {
    [a.x, a.y, a.z, b.x, b.y, b.z]
}

/// One body of the tree. Body 0 is the floating root; body `i > 0` hangs from `parent < i` on a
/// revolute joint whose frame is the body's own frame.
#[derive(Debug, Clone)]
pub struct Body {
    /// Parent body (`None` for the root).
    pub parent: Option<usize>,
    /// Pose of this body's frame in its parent's frame at joint angle zero (the URDF origin).
    pub joint_origin: Isometry3<f64>,
    /// Joint axis in this body's frame.
    pub axis: Unit<Vector3<f64>>,
    pub mass: f64,
    /// Centre of mass in the body frame.
    pub com: Point3<f64>,
    /// Rotational inertia about the centre of mass, in the body frame.
    pub inertia: Matrix3<f64>,
    /// Reflected rotor inertia on the joint's degree of freedom (MuJoCo's `armature`).
    pub armature: f64,
}

/// A tree of bodies, ordered so that parents come before children.
#[derive(Debug, Clone)]
pub struct Tree {
    bodies: Vec<Body>,
    /// For each body, the generalized-velocity indices that move it: the root's six, then every
    /// joint from the root down to its own (increasing).
    paths: Vec<Vec<usize>>,
    /// For each generalized velocity, the ones above it: the root's six form a chain, and a
    /// joint's are its body's path without itself. The mass matrix couples a DoF only with these
    /// and its descendants, which is the sparsity the factorisation keeps.
    ancestors: Vec<Vec<usize>>,
}

impl Tree {
    pub fn new(bodies: Vec<Body>) -> Result<Tree, String> {
        if bodies.is_empty() || bodies[0].parent.is_some() {
            return Err("body 0 must be the root (no parent)".into());
        }
        let mut paths: Vec<Vec<usize>> = Vec::with_capacity(bodies.len());
        for (i, b) in bodies.iter().enumerate() {
            if !(b.mass.is_finite() && b.mass > 0.0) {
                return Err(format!("body {i}: mass {} must be positive", b.mass));
            }
            let path = match b.parent {
                None if i == 0 => (0..6).collect(),
                Some(p) if p < i => {
                    let mut path = paths[p].clone();
                    path.push(Tree::dof(i));
                    path
                }
                _ => return Err(format!("body {i}: parent must come before it")),
            };
            paths.push(path);
        }
        let mut ancestors: Vec<Vec<usize>> = (0..6).map(|k| (0..k).collect()).collect();
        for path in &paths[1..] {
            ancestors.push(path[..path.len() - 1].to_vec());
        }
        Ok(Tree {
            bodies,
            paths,
            ancestors,
        })
    }

    pub fn bodies(&self) -> &[Body] {
        &self.bodies
    }

    /// Number of generalized velocities: 6 + joints.
    pub fn ndofs(&self) -> usize {
        5 + self.bodies.len()
    }

    /// Generalized-velocity index of body `i`'s joint (`i > 0`).
    #[inline]
    pub fn dof(i: usize) -> usize {
        5 + i
    }

    /// Generalized-velocity indices that move body `b`.
    pub fn path(&self, b: usize) -> &[usize] {
        &self.paths[b]
    }
}

/// Everything computed from one configuration and velocity, reused by the dynamics and by the
/// constraint rows.
#[derive(Debug, Clone)]
pub struct Dynamics {
    n: usize,
    /// World pose of every body frame.
    pub poses: Vec<Isometry3<f64>>,
    /// World motion subspace of every generalized velocity (see the crate docs).
    pub subspace: Vec<Spatial>,
    /// Mass matrix, row-major n x n, then overwritten by its Cholesky factor (lower).
    mass: Vec<f64>,
    /// Bias forces (gravity, Coriolis, centrifugal), one per generalized velocity.
    pub bias: Vec<f64>,
    /// World spatial velocity of every body.
    pub velocity: Vec<Spatial>,
    /// World spatial inertias of every body and, accumulated, of its subtree (6 x 6, row-major).
    inertia: Vec<[f64; 36]>,
    composite: Vec<[f64; 36]>,
    /// Newton-Euler scratch (bias accelerations and forces per body), kept to spare the physics
    /// step two allocations.
    accel: Vec<Spatial>,
    force: Vec<Spatial>,
    ancestors: Vec<Vec<usize>>,
    factored: bool,
}

#[inline]
fn mul6(m: &[f64; 36], v: &Spatial) -> Spatial {
    std::array::from_fn(|r| {
        let row = &m[r * 6..r * 6 + 6];
        row[0] * v[0]
            + row[1] * v[1]
            + row[2] * v[2]
            + row[3] * v[3]
            + row[4] * v[4]
            + row[5] * v[5]
    })
}

/// Spatial inertia about the world origin of mass `m` with centre `c` and rotational inertia `ic`
/// about the centre (world axes).
fn spatial_inertia(m: f64, c: &Vector3<f64>, ic: &Matrix3<f64>) -> [f64; 36] {
    let cc = c.dot(c);
    let top_left = ic + m * (Matrix3::identity() * cc - c * c.transpose());
    let cx = Matrix3::new(0.0, -c.z, c.y, c.z, 0.0, -c.x, -c.y, c.x, 0.0) * m;
    let mut out = [0.0; 36];
    for r in 0..3 {
        for k in 0..3 {
            out[r * 6 + k] = top_left[(r, k)];
            out[r * 6 + 3 + k] = cx[(r, k)];
            out[(r + 3) * 6 + k] = cx[(k, r)];
        }
        out[(r + 3) * 6 + 3 + r] = m;
    }
    out
}

/// Motion cross product `a x b`.
#[inline]
fn cross_motion(a: &Spatial, b: &Spatial) -> Spatial {
    let (aw, av) = split(a);
    let (bw, bv) = split(b);
    join(&aw.cross(&bw), &(aw.cross(&bv) + av.cross(&bw)))
}

/// Force cross product `a x* f`.
#[inline]
fn cross_force(a: &Spatial, f: &Spatial) -> Spatial {
    let (aw, av) = split(a);
    let (fn_, ff) = split(f);
    join(&(aw.cross(&fn_) + av.cross(&ff)), &aw.cross(&ff))
}

impl Dynamics {
    pub fn new(tree: &Tree) -> Dynamics {
        let n = tree.ndofs();
        let nb = tree.bodies.len();
        Dynamics {
            n,
            poses: vec![Isometry3::identity(); nb],
            subspace: vec![[0.0; 6]; n],
            mass: vec![0.0; n * n],
            bias: vec![0.0; n],
            velocity: vec![[0.0; 6]; nb],
            inertia: vec![[0.0; 36]; nb],
            composite: vec![[0.0; 36]; nb],
            accel: vec![[0.0; 6]; nb],
            force: vec![[0.0; 6]; nb],
            ancestors: tree.ancestors.clone(),
            factored: false,
        }
    }

    /// Body poses, motion subspaces and body spatial velocities for root pose `root`, joint
    /// angles `q` and generalized velocity `v`: all that a readout needs.
    pub fn kinematics(&mut self, tree: &Tree, root: &Isometry3<f64>, q: &[f64], v: &[f64]) {
        let nb = tree.bodies.len();
        assert_eq!(q.len() + 1, nb, "one joint angle per non-root body");
        assert_eq!(v.len(), self.n, "one velocity per degree of freedom");
        self.poses[0] = *root;
        let p0 = root.translation.vector;
        for k in 0..3 {
            let e = Vector3::ith(k, 1.0);
            self.subspace[k] = join(&e, &p0.cross(&e));
            self.subspace[3 + k] = join(&Vector3::zeros(), &e);
        }
        self.velocity[0] =
            std::array::from_fn(|k| (0..6).map(|d| self.subspace[d][k] * v[d]).sum::<f64>());
        for (i, body) in tree.bodies.iter().enumerate().skip(1) {
            let p = body.parent.expect("non-root");
            let rot = UnitQuaternion::from_axis_angle(&body.axis, q[i - 1]);
            self.poses[i] = self.poses[p] * body.joint_origin * rot;
            let pose = &self.poses[i];
            let a = pose.rotation * body.axis.into_inner();
            let o = pose.translation.vector;
            let di = Tree::dof(i);
            let s = join(&a, &o.cross(&a));
            self.subspace[di] = s;
            self.velocity[i] = std::array::from_fn(|k| self.velocity[p][k] + s[k] * v[di]);
        }
        self.factored = false;
    }

    /// [`Dynamics::kinematics`], then the mass matrix and the bias under gravity `gravity`
    /// (world acceleration, e.g. -9.81 z).
    pub fn update(
        &mut self,
        tree: &Tree,
        root: &Isometry3<f64>,
        q: &[f64],
        v: &[f64],
        gravity: &Vector3<f64>,
    ) {
        self.kinematics(tree, root, q, v);
        let nb = tree.bodies.len();
        for (i, body) in tree.bodies.iter().enumerate() {
            let pose = &self.poses[i];
            let r = pose.rotation.to_rotation_matrix();
            let c = pose * body.com;
            let ic = r.matrix() * body.inertia * r.matrix().transpose();
            self.inertia[i] = spatial_inertia(body.mass, &c.coords, &ic);
        }

        // Composite inertias, leaves first.
        self.composite.copy_from_slice(&self.inertia);
        for i in (1..nb).rev() {
            let p = tree.bodies[i].parent.expect("non-root");
            let child = self.composite[i];
            for (a, b) in self.composite[p].iter_mut().zip(child.iter()) {
                *a += b;
            }
        }

        // Mass matrix: M[i][j] = S_j . (I^c_i S_i) along each path.
        let n = self.n;
        self.mass.iter_mut().for_each(|m| *m = 0.0);
        for i in 1..nb {
            let di = Tree::dof(i);
            let f = mul6(&self.composite[i], &self.subspace[di]);
            for &dj in &tree.paths[i] {
                let m = dot6(&self.subspace[dj], &f);
                self.mass[di * n + dj] = m;
                self.mass[dj * n + di] = m;
            }
            self.mass[di * n + di] += tree.bodies[i].armature;
        }
        for a in 0..6 {
            let f = mul6(&self.composite[0], &self.subspace[a]);
            for b in 0..6 {
                self.mass[a * n + b] = dot6(&self.subspace[b], &f);
            }
        }

        // Bias by recursive Newton-Euler with zero joint accelerations; gravity enters as an
        // upward acceleration of the root.
        let (w0, _) = split(&self.velocity[0]);
        let vo = Vector3::new(v[3], v[4], v[5]);
        let accel = &mut self.accel;
        accel[0] = join(&Vector3::zeros(), &(vo.cross(&w0) - gravity));
        for i in 1..nb {
            let p = tree.bodies[i].parent.expect("non-root");
            let di = Tree::dof(i);
            let c = cross_motion(&self.velocity[i], &self.subspace[di]);
            accel[i] = std::array::from_fn(|k| accel[p][k] + c[k] * v[di]);
        }
        let force = &mut self.force;
        for i in 0..nb {
            let ia = mul6(&self.inertia[i], &accel[i]);
            let h = mul6(&self.inertia[i], &self.velocity[i]);
            let vxh = cross_force(&self.velocity[i], &h);
            force[i] = std::array::from_fn(|k| ia[k] + vxh[k]);
        }
        for i in (1..nb).rev() {
            let p = tree.bodies[i].parent.expect("non-root");
            let fi = force[i];
            self.bias[Tree::dof(i)] = dot6(&self.subspace[Tree::dof(i)], &fi);
            for k in 0..6 {
                force[p][k] += fi[k];
            }
        }
        for d in 0..6 {
            self.bias[d] = dot6(&self.subspace[d], &self.force[0]);
        }
        self.factored = false;
    }

    /// `M[i][j]` (before [`Dynamics::factor`]).
    pub fn mass(&self, i: usize, j: usize) -> f64 {
        assert!(!self.factored, "the mass matrix was factored");
        self.mass[i * self.n + j]
    }

    /// Replaces the mass matrix by its factor `L` with `M = L^T L`, `L` lower triangular with the
    /// tree's sparsity (Featherstone's LTL): `L[i][j]` is nonzero only for `j` above `i`, so
    /// nothing fills in and every solve below touches only ancestor pairs.
    pub fn factor(&mut self) -> Result<(), String> {
        let n = self.n;
        let h = &mut self.mass;
        for k in (0..n).rev() {
            let d = h[k * n + k];
            if d.is_nan() || d <= 0.0 {
                return Err(format!("mass matrix not positive definite at {k} ({d})"));
            }
            let d = d.sqrt();
            h[k * n + k] = d;
            let above = &self.ancestors[k];
            for &i in above {
                h[k * n + i] /= d;
            }
            for (a, &i) in above.iter().enumerate() {
                let hki = h[k * n + i];
                for &j in &above[..a] {
                    h[i * n + j] -= hki * h[k * n + j];
                }
                h[i * n + i] -= hki * hki;
            }
        }
        self.factored = true;
        Ok(())
    }

    /// `x <- L^{-T} x`.
    pub fn solve_transposed(&self, x: &mut [f64]) {
        debug_assert!(self.factored);
        let n = self.n;
        for i in (0..n).rev() {
            let xi = x[i] / self.mass[i * n + i];
            x[i] = xi;
            for &j in &self.ancestors[i] {
                x[j] -= self.mass[i * n + j] * xi;
            }
        }
    }

    /// `x <- L^{-1} x`.
    pub fn solve_factor(&self, x: &mut [f64]) {
        debug_assert!(self.factored);
        let n = self.n;
        for i in 0..n {
            let s: f64 = self.ancestors[i]
                .iter()
                .map(|&j| self.mass[i * n + j] * x[j])
                .sum();
            x[i] = (x[i] - s) / self.mass[i * n + i];
        }
    }

    /// `y <- L^{-T} y` for a `y` that is zero outside `path` (a body's path, increasing): the
    /// result is too, so only `values[k]` at `path[k]` are read and written.
    pub fn solve_transposed_on_path(&self, path: &[usize], values: &mut [f64]) {
        debug_assert!(self.factored);
        let n = self.n;
        for k in (0..path.len()).rev() {
            let i = path[k];
            let yi = values[k] / self.mass[i * n + i];
            values[k] = yi;
            // The ancestors of path[k] are exactly path[..k].
            for (vj, &j) in values[..k].iter_mut().zip(&path[..k]) {
                *vj -= self.mass[i * n + j] * yi;
            }
        }
    }

    /// `x <- M^{-1} x`.
    pub fn solve(&self, x: &mut [f64]) {
        self.solve_transposed(x);
        self.solve_factor(x);
    }

    /// The wrench of a unit force along `dir` at world point `x` (moment about the origin,
    /// force): dotted with a motion subspace it is that DoF's Jacobian entry for the point's
    /// velocity along `dir`.
    pub fn point_wrench(x: &Vector3<f64>, dir: &Vector3<f64>) -> Spatial {
        join(&x.cross(dir), dir)
    }

    /// World velocity of the body-`b` point at world position `x`.
    pub fn point_velocity(&self, b: usize, x: &Vector3<f64>) -> Vector3<f64> {
        let (w, vo) = split(&self.velocity[b]);
        vo + w.cross(x)
    }
}

#[cfg(test)]
mod tests;
