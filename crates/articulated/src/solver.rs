//! Velocity-level constraints on a [`Dynamics`]: point contacts with a Coulomb friction cone and
//! one-sided joint limits, solved by projected Gauss-Seidel.
//!
//! Each row `r` asks `J_r v+ >= target_r` (contact normals, limits) or bounds a friction impulse by
//! the cone of its contact. With `M = L L^T` the solver works on `Y_r = L^{-1} J_r^T`: then
//! `J_r v+ = J_r v_free + Y_r . u` with `u = sum_r Y_r lambda_r`, a row update costs two n-vector
//! passes, and `v+ = v_free + L^{-T} u` needs one triangular solve at the end. No Delassus matrix is
//! formed: with 28 sole contact points (84 rows) it would cost more than the sweeps it speeds up.

use crate::Dynamics;

#[derive(Debug, Clone, Copy)]
enum Group {
    /// Normal row, then two tangent rows; friction coefficient.
    Contact { row: usize, mu: f64 },
    /// One row, `lambda >= 0`.
    Unilateral { row: usize },
}

/// The rows of one physics step.
#[derive(Debug, Clone)]
pub struct Constraints {
    n: usize,
    /// Row-major Jacobian rows, overwritten by `Y_r` in [`Constraints::solve`].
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
            jac: Vec::new(),
            target: Vec::new(),
            lambda: Vec::new(),
            groups: Vec::new(),
            free: Vec::new(),
            diag: Vec::new(),
        }
    }

    pub fn clear(&mut self) {
        self.jac.clear();
        self.target.clear();
        self.lambda.clear();
        self.groups.clear();
    }

    pub fn rows(&self) -> usize {
        self.target.len()
    }

    fn push_row(&mut self, target: f64, warm: f64) -> usize {
        let r = self.target.len();
        self.jac.resize((r + 1) * self.n, 0.0);
        self.target.push(target);
        self.lambda.push(warm);
        r
    }

    /// Mutable Jacobian row `r` (zero until written).
    pub fn jacobian_mut(&mut self, r: usize) -> &mut [f64] {
        &mut self.jac[r * self.n..(r + 1) * self.n]
    }

    /// A contact: three rows (normal, tangent, tangent) whose Jacobians the caller fills through
    /// [`Constraints::jacobian_mut`]; the normal velocity must reach `normal_target`, the tangent
    /// impulses stay within `mu` times the normal one. `warm` are the impulses to start from.
    /// Returns the normal row's index.
    pub fn add_contact(&mut self, normal_target: f64, mu: f64, warm: [f64; 3]) -> usize {
        let row = self.push_row(normal_target, warm[0].max(0.0));
        self.push_row(0.0, warm[1]);
        self.push_row(0.0, warm[2]);
        self.groups.push(Group::Contact { row, mu });
        row
    }

    /// A one-sided row `J v >= target` with a non-negative impulse. Returns its index.
    pub fn add_unilateral(&mut self, target: f64, warm: f64) -> usize {
        let row = self.push_row(target, warm.max(0.0));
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
            let row = &mut self.jac[r * n..(r + 1) * n];
            self.free.push(row.iter().zip(v.iter()).map(|(a, b)| a * b).sum());
            dynamics.solve_lower(row);
            let d: f64 = row.iter().map(|y| y * y).sum();
            self.diag.push(d.max(1e-12));
        }
        let mut u = vec![0.0; n];
        for r in 0..m {
            let l = self.lambda[r];
            if l != 0.0 {
                axpy(l, &self.jac[r * n..(r + 1) * n], &mut u);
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
                    Group::Contact { row, mu } => {
                        let ln = self.relax(row, &u).max(0.0);
                        change = change.max(self.apply(row, ln, &mut u));
                        let t1 = self.relax(row + 1, &u);
                        let t2 = self.relax(row + 2, &u);
                        let norm = (t1 * t1 + t2 * t2).sqrt();
                        let limit = mu * ln;
                        let scale = if norm > limit { limit / norm } else { 1.0 };
                        change = change.max(self.apply(row + 1, t1 * scale, &mut u));
                        change = change.max(self.apply(row + 2, t2 * scale, &mut u));
                    }
                }
            }
            stats.sweeps = sweep + 1;
            stats.residual = change;
            if change < tolerance {
                break;
            }
        }
        dynamics.solve_upper(&mut u);
        for (vi, ui) in v.iter_mut().zip(&u) {
            *vi += ui;
        }
        stats
    }

    /// The impulse row `r` would take on its own to meet its target (unprojected).
    #[inline]
    fn relax(&self, r: usize, u: &[f64]) -> f64 {
        let y = &self.jac[r * self.n..(r + 1) * self.n];
        let w = self.free[r] + y.iter().zip(u).map(|(a, b)| a * b).sum::<f64>();
        self.lambda[r] + (self.target[r] - w) / self.diag[r]
    }

    /// Sets row `r`'s impulse to `l`, updating `u`; returns the velocity change it made.
    #[inline]
    fn apply(&mut self, r: usize, l: f64, u: &mut [f64]) -> f64 {
        let delta = l - self.lambda[r];
        if delta == 0.0 {
            return 0.0;
        }
        self.lambda[r] = l;
        axpy(delta, &self.jac[r * self.n..(r + 1) * self.n], u);
        delta.abs() * self.diag[r]
    }
}

#[inline]
fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}
