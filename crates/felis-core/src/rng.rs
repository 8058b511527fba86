//! A small, seedable, checkpointable random number generator (xoshiro256++).
//!
//! felis owns its generator so that a run is bit-identical from a seed on every platform and the
//! whole generator state fits in a checkpoint as four words.

/// xoshiro256++ seeded through SplitMix64.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rng {
    s: [u64; 4],
}

fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator for `stream` of `seed`: different streams of one seed are independent.
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut x = seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
        let s = [
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
        ];
        Rng { s }
    }

    /// The raw state, for checkpoints.
    pub fn state(&self) -> [u64; 4] {
        self.s
    }

    /// Rebuild from a saved state; an all-zero state is the one state xoshiro cannot leave.
    pub fn from_state(s: [u64; 4]) -> Option<Self> {
        (s != [0; 4]).then_some(Rng { s })
    }

    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform on [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform on (0, 1]: safe to take the logarithm of.
    pub fn uniform_open0(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform integer in [0, n), without modulo bias (Lemire's multiply-and-reject). `n` > 0.
    pub fn below(&mut self, n: u64) -> u64 {
        debug_assert!(n > 0);
        let threshold = n.wrapping_neg() % n;
        loop {
            let m = (self.next_u64() as u128) * (n as u128);
            if (m as u64) >= threshold {
                return (m >> 64) as u64;
            }
        }
    }

    /// Standard normal (Box-Muller, one value per call so that no half-used pair hides in the state).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform_open0();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// K ~ Geom(rho) as the paper defines it: P(K = m) = (1 - rho) rho^m, m = 0, 1, 2, ...
    /// (so P(K >= m) = rho^m and E K = rho / (1 - rho)); `rho` in [0, 1).
    pub fn geometric(&mut self, rho: f64) -> u64 {
        if rho <= 0.0 {
            return 0;
        }
        // Inversion: K >= m  <=>  U <= rho^m  <=>  ln U / ln rho >= m.
        let k = (self.uniform_open0().ln() / rho.ln()).floor();
        k.min(u32::MAX as f64) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_and_seeds_differ_and_repeat() {
        let a: Vec<u64> = (0..4).map(|_| Rng::new(1, 0).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]), "same seed must repeat");
        assert_ne!(Rng::new(1, 0).next_u64(), Rng::new(1, 1).next_u64());
        assert_ne!(Rng::new(1, 0).next_u64(), Rng::new(2, 0).next_u64());
    }

    #[test]
    fn state_round_trip_continues_the_sequence() {
        let mut r = Rng::new(7, 3);
        r.next_u64();
        let mut copy = Rng::from_state(r.state()).unwrap();
        for _ in 0..10 {
            assert_eq!(r.next_u64(), copy.next_u64());
        }
        assert!(Rng::from_state([0; 4]).is_none());
    }

    #[test]
    fn geometric_has_the_papers_mean_and_law() {
        let mut r = Rng::new(11, 0);
        for &rho in &[0.5, 0.9] {
            let n = 400_000;
            let mut zeros = 0u64;
            let mut sum = 0u64;
            for _ in 0..n {
                let k = r.geometric(rho);
                sum += k;
                zeros += (k == 0) as u64;
            }
            let mean = sum as f64 / n as f64;
            let expected = rho / (1.0 - rho);
            // standard deviation of the mean: sqrt(rho)/(1-rho)/sqrt(n)
            let tol = 5.0 * rho.sqrt() / (1.0 - rho) / (n as f64).sqrt();
            assert!(
                (mean - expected).abs() < tol,
                "rho {rho}: mean {mean} vs {expected}"
            );
            let p0 = zeros as f64 / n as f64;
            assert!(
                (p0 - (1.0 - rho)).abs() < 0.005,
                "P(K=0) {p0} vs {}",
                1.0 - rho
            );
        }
        assert_eq!(r.geometric(0.0), 0);
    }

    #[test]
    fn below_is_uniform_and_in_range() {
        let mut r = Rng::new(5, 0);
        let mut counts = [0u32; 7];
        for _ in 0..70_000 {
            counts[r.below(7) as usize] += 1;
        }
        for c in counts {
            assert!((c as i64 - 10_000).abs() < 500, "counts {counts:?}");
        }
    }

    #[test]
    fn normal_has_unit_moments() {
        let mut r = Rng::new(9, 0);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "var {var}");
    }
}
