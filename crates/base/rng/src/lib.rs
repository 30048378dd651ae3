//! Seeded randomness for everything the project samples (exploration noise, flow noise, procedural
//! motions, data shuffles): a splitmix64 stream, so a run is reproducible from its seed on any
//! machine and thread count (candle's CPU sampler draws from a thread-local generator).

/// A seeded stream of uniform and Gaussian samples.
#[derive(Debug, Clone)]
pub struct Noise {
    state: u64,
    spare: Option<f64>,
}

impl Noise {
    pub fn new(seed: u64) -> Noise {
        Noise {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
            spare: None,
        }
    }

    fn uniform(&mut self) -> f64 {
        // splitmix64
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// One standard normal sample (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (u, v) = (self.uniform(), self.uniform());
        let r = (-2.0 * u.ln()).sqrt();
        let a = std::f64::consts::TAU * v;
        self.spare = Some(r * a.sin());
        r * a.cos()
    }

    /// A uniform sample in [0, 1).
    pub fn unit(&mut self) -> f64 {
        self.uniform()
    }
}

impl Noise {
    /// A uniform sample in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// A uniform index below `n` (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.uniform() * n as f64) as usize).min(n - 1)
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }

    /// One element of a non-empty slice.
    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }

    /// Shuffles in place (Fisher-Yates).
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            items.swap(i, self.below(i + 1));
        }
    }

    /// An independent stream for item `k` of a collection, so that items can be drawn in any order
    /// (or in parallel) and each still depends only on the seed and its index.
    pub fn fork(seed: u64, k: u64) -> Noise {
        let mut n = Noise::new(seed);
        n.state ^= k.wrapping_mul(0xD1B5_4A32_D192_ED03);
        n.uniform();
        n
    }
}

#[cfg(test)]
mod tests {
    use super::Noise;

    #[test]
    fn a_seed_fixes_the_stream_and_another_seed_changes_it() {
        let a: Vec<f64> = (0..8)
            .map({
                let mut n = Noise::new(7);
                move |_| n.normal()
            })
            .collect();
        let b: Vec<f64> = (0..8)
            .map({
                let mut n = Noise::new(7);
                move |_| n.normal()
            })
            .collect();
        assert_eq!(a, b);
        assert_ne!(Noise::new(8).normal(), a[0]);
    }

    #[test]
    fn normals_have_unit_variance_and_indices_cover_their_range() {
        let mut n = Noise::new(1);
        let xs: Vec<f64> = (0..20_000).map(|_| n.normal()).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
        let mut seen = [0usize; 5];
        for _ in 0..5_000 {
            seen[n.below(5)] += 1;
        }
        assert!(seen.iter().all(|&c| (800..1200).contains(&c)), "{seen:?}");
    }

    #[test]
    fn forks_are_independent_of_draw_order() {
        let a = Noise::fork(3, 10).normal();
        let _ = Noise::fork(3, 11).normal();
        assert_eq!(Noise::fork(3, 10).normal(), a);
        assert_ne!(Noise::fork(3, 11).normal(), a);
    }
}
