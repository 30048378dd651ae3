//! Velocity-level constraints on a [`Dynamics`]: point contacts with a Coulomb friction cone and
//! one-sided joint limits, solved by projected Gauss-Seidel.
//!
//! Each row `r` asks `J_r v+ >= target_r` (contact normals, limits) or bounds a friction impulse by
//! the cone of its contact. With `M = L^T L` the solver works on `Y_r = L^{-T} J_r^T`: then
//! `J_r v+ = J_r v_free + Y_r . u` with `u = sum_r Y_r lambda_r`, and `v+ = v_free + L^{-1} u`
//! needs one triangular solve at the end. A row acts on one body, so `J_r` and, through the
//! tree-sparse factor, `Y_r` are zero outside that body's path (12 of the G1's 35 DoFs for a foot):
//! rows are stored on their path, and a row update costs two passes over it. No Delassus matrix is
//! formed: with 28 sole contact points (84 rows) it would cost more than the sweeps it speeds up.

use crate::Dynamics;

#[derive(Debug, Clone, Copy)]
enum Group {
    /// Normal row, then two tangent rows on the same path; friction coefficient; and, once
    /// [`Constraints::solve`] has the `Y` rows, the Gram entries `Y_a . Y_b` of the three rows
    /// (nn, n1, n2, 11, 12, 22), which let one pass over the path update all three.
    Contact { row: usize, mu: f64, gram: [f64; 6] },
    /// One row, `lambda >= 0`.
    Unilateral { row: usize },
}

/// The rows of one physics step.
#[derive(Debug, Clone)]
pub struct Constraints {
    n: usize,
    /// Row `r` lives on DoFs `index[start[r]..start[r + 1]]` with Jacobian entries `jac[..]` there,
    /// overwritten by `Y_r` in [`Constraints::solve`].
    start: Vec<usize>,
    index: Vec<usize>,
    jac: Vec<f64>,
    target: Vec<f64>,
    lambda: Vec<f64>,
    groups: Vec<Group>,
    free: Vec<f64>,
    diag: Vec<f64>,
}

/// How a solve went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveStats {
    pub rows: usize,
    pub sweeps: usize,
    /// Largest velocity change (m/s or rad/s) any row made in the last sweep.
    pub residual: f64,
}

impl Constraints {
    pub fn new(ndofs: usize) -> Constraints {
        Constraints {
            n: ndofs,
            start: vec![0],
            index: Vec::new(),
            jac: Vec::new(),
            target: Vec::new(),
            lambda: Vec::new(),
            groups: Vec::new(),
            free: Vec::new(),
            diag: Vec::new(),
        }
    }

    pub fn clear(&mut self) {
        self.start.truncate(1);
        self.index.clear();
        self.jac.clear();
        self.target.clear();
        self.lambda.clear();
        self.groups.clear();
    }

    pub fn rows(&self) -> usize {
        self.target.len()
    }

    fn push_row(&mut self, path: &[usize], target: f64, warm: f64) -> usize {
        debug_assert!(path.iter().all(|&i| i < self.n));
        let r = self.target.len();
        self.index.extend_from_slice(path);
        self.jac.resize(self.index.len(), 0.0);
        self.start.push(self.index.len());
        self.target.push(target);
        self.lambda.push(warm);
        r
    }

    /// Jacobian entries of row `r` on its path (zero until written).
    pub fn jacobian_mut(&mut self, r: usize) -> &mut [f64] {
        &mut self.jac[self.start[r]..self.start[r + 1]]
    }

    /// A contact on the body whose path (see [`crate::Tree::path`]) is `path`: three rows
    /// (normal, tangent, tangent) whose Jacobians the caller fills through
    /// [`Constraints::jacobian_mut`]; the normal velocity must reach `normal_target`, the tangent
    /// impulses stay within `mu` times the normal one. `warm` are the impulses to start from.
    /// Returns the normal row's index.
    pub fn add_contact(
        &mut self,
        path: &[usize],
        normal_target: f64,
        mu: f64,
        warm: [f64; 3],
    ) -> usize {
        let row = self.push_row(path, normal_target, warm[0].max(0.0));
        self.push_row(path, 0.0, warm[1]);
        self.push_row(path, 0.0, warm[2]);
        self.groups.push(Group::Contact {
            row,
            mu,
            gram: [0.0; 6],
        });
        row
    }

    /// A one-sided row `J v >= target` with a non-negative impulse, on a body path. Returns its
    /// index.
    pub fn add_unilateral(&mut self, path: &[usize], target: f64, warm: f64) -> usize {
        let row = self.push_row(path, target, warm.max(0.0));
        self.groups.push(Group::Unilateral { row });
        row
    }

    /// The impulse row `r` carried in the last solve.
    pub fn impulse(&self, r: usize) -> f64 {
        self.lambda[r]
    }

    /// Solves the rows on `dynamics` (whose mass matrix must be factored) and adds the constraint
    /// impulses' effect to `v` (the unconstrained velocity on entry, the constrained one on exit).
    pub fn solve(
        &mut self,
        dynamics: &Dynamics,
        v: &mut [f64],
        max_sweeps: usize,
        tolerance: f64,
    ) -> SolveStats {
        let n = self.n;
        let m = self.rows();
        assert_eq!(v.len(), n);
        self.free.clear();
        self.diag.clear();
        for r in 0..m {
            let (a, b) = (self.start[r], self.start[r + 1]);
            let (path, row) = (&self.index[a..b], &mut self.jac[a..b]);
            self.free
                .push(row.iter().zip(path).map(|(j, &i)| j * v[i]).sum());
            dynamics.solve_transposed_on_path(path, row);
            let d: f64 = row.iter().map(|y| y * y).sum();
            self.diag.push(d.max(1e-12));
        }
        for g in &mut self.groups {
            if let Group::Contact { row, gram, .. } = g {
                let (a, b) = (self.start[*row], self.start[*row + 1]);
                let len = b - a;
                let y = |k: usize| &self.jac[a + k * len..a + (k + 1) * len];
                let dot = |p: &[f64], q: &[f64]| p.iter().zip(q).map(|(x, z)| x * z).sum::<f64>();
                *gram = [
                    self.diag[*row],
                    dot(y(0), y(1)),
                    dot(y(0), y(2)),
                    self.diag[*row + 1],
                    dot(y(1), y(2)),
                    self.diag[*row + 2],
                ];
            }
        }
        let mut u = vec![0.0; n];
        for r in 0..m {
            let l = self.lambda[r];
            if l != 0.0 {
                self.scatter(r, l, &mut u);
            }
        }
        let mut stats = SolveStats {
            rows: m,
            sweeps: 0,
            residual: 0.0,
        };
        for sweep in 0..max_sweeps {
            let mut change: f64 = 0.0;
            for g in 0..self.groups.len() {
                match self.groups[g] {
                    Group::Unilateral { row } => {
                        let l = self.relax(row, &u).max(0.0);
                        change = change.max(self.apply(row, l, &mut u));
                    }
                    Group::Contact { row, mu, gram } => {
                        change = change.max(self.contact(row, mu, &gram, &mut u));
                    }
                }
            }
            stats.sweeps = sweep + 1;
            stats.residual = change;
            if change < tolerance {
                break;
            }
        }
        // One-row groups (limits) get the last word: a few sweeps over them alone, each cheap,
        // so that an unconverged contact solve leaves its error in the contacts' push-out (which
        // the next step absorbs) rather than in a joint driven past its limit.
        for _ in 0..max_sweeps {
            let mut change: f64 = 0.0;
            for g in 0..self.groups.len() {
                if let Group::Unilateral { row } = self.groups[g] {
                    let l = self.relax(row, &u).max(0.0);
                    change = change.max(self.apply(row, l, &mut u));
                }
            }
            if change < tolerance {
                break;
            }
        }
        dynamics.solve_factor(&mut u);
        for (vi, ui) in v.iter_mut().zip(&u) {
            *vi += ui;
        }
        stats
    }

    /// The impulse row `r` would take on its own to meet its target (unprojected).
    #[inline]
    fn relax(&self, r: usize, u: &[f64]) -> f64 {
        let (a, b) = (self.start[r], self.start[r + 1]);
        let w = self.free[r]
            + self.jac[a..b]
                .iter()
                .zip(&self.index[a..b])
                .map(|(y, &i)| y * u[i])
                .sum::<f64>();
        self.lambda[r] + (self.target[r] - w) / self.diag[r]
    }

    /// One Gauss-Seidel step of a contact: the normal impulse to its target, then the two
    /// tangent impulses jointly (2 x 2 solve) to zero slip, projected onto the friction disk. The
    /// three rows share a path, so their velocities come from one pass over it and the Gram
    /// entries carry the normal update into the tangents'.
    #[inline]
    fn contact(&mut self, row: usize, mu: f64, g: &[f64; 6], u: &mut [f64]) -> f64 {
        let (a, b) = (self.start[row], self.start[row + 1]);
        let len = b - a;
        let idx = &self.index[a..b];
        let (yn, rest) = self.jac[a..a + 3 * len].split_at(len);
        let (y1, y2) = rest.split_at(len);
        let (mut wn, mut w1, mut w2) = (self.free[row], self.free[row + 1], self.free[row + 2]);
        for k in 0..len {
            let ui = u[idx[k]];
            wn += yn[k] * ui;
            w1 += y1[k] * ui;
            w2 += y2[k] * ui;
        }
        let [gnn, gn1, gn2, g11, g12, g22] = *g;
        let ln_old = self.lambda[row];
        let ln = (ln_old + (self.target[row] - wn) / gnn.max(1e-12)).max(0.0);
        let dn = ln - ln_old;
        w1 += gn1 * dn;
        w2 += gn2 * dn;
        let det = g11 * g22 - g12 * g12;
        let (l1_old, l2_old) = (self.lambda[row + 1], self.lambda[row + 2]);
        let (mut l1, mut l2) = if det > 1e-12 * g11 * g22 {
            (
                l1_old - (g22 * w1 - g12 * w2) / det,
                l2_old - (g11 * w2 - g12 * w1) / det,
            )
        } else {
            (l1_old - w1 / g11.max(1e-12), l2_old - w2 / g22.max(1e-12))
        };
        let norm = (l1 * l1 + l2 * l2).sqrt();
        let limit = mu * ln;
        if norm > limit {
            // Sliding: Coulomb friction opposes the slip at its full bound. (Scaling the sticking
            // impulse back onto the disk instead would tilt it wherever the tangents couple, e.g.
            // at a corner, and under-brake.)
            let slip = (w1 * w1 + w2 * w2).sqrt();
            let (dir1, dir2) = if slip > 1e-12 {
                (-w1 / slip, -w2 / slip)
            } else {
                (l1 / norm, l2 / norm)
            };
            l1 = limit * dir1;
            l2 = limit * dir2;
        }
        let (d1, d2) = (l1 - l1_old, l2 - l2_old);
        self.lambda[row] = ln;
        self.lambda[row + 1] = l1;
        self.lambda[row + 2] = l2;
        if dn != 0.0 || d1 != 0.0 || d2 != 0.0 {
            for k in 0..len {
                u[idx[k]] += yn[k] * dn + y1[k] * d1 + y2[k] * d2;
            }
        }
        (dn.abs() * gnn).max(d1.abs() * g11).max(d2.abs() * g22)
    }

    /// `u += l Y_r`.
    #[inline]
    fn scatter(&self, r: usize, l: f64, u: &mut [f64]) {
        let (a, b) = (self.start[r], self.start[r + 1]);
        for (y, &i) in self.jac[a..b].iter().zip(&self.index[a..b]) {
            u[i] += l * y;
        }
    }

    /// Sets row `r`'s impulse to `l`, updating `u`; returns the velocity change it made.
    #[inline]
    fn apply(&mut self, r: usize, l: f64, u: &mut [f64]) -> f64 {
        let delta = l - self.lambda[r];
        if delta == 0.0 {
            return 0.0;
        }
        self.lambda[r] = l;
        self.scatter(r, delta, u);
        delta.abs() * self.diag[r]
    }
}
