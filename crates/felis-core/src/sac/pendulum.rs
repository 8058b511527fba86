//! Gymnasium's Pendulum-v1 in Rust, and a test that the SAC learner learns it.
//!
//! Dynamics as Gymnasium's: g = 10, m = l = 1, dt = 0.05, torque clipped to 2, speed to 8;
//! reward `-(th^2 + 0.1 thdot^2 + 0.001 u^2)` with `th` normalised to [-pi, pi); state
//! `[cos th, sin th, thdot]`; episodes start at `th ~ U(-pi, pi)`, `thdot ~ U(-1, 1)` and are cut
//! after 200 steps.
use crate::rng::Rng;
use std::f64::consts::PI;

pub const MAX_TORQUE: f64 = 2.0;
pub const EPISODE_STEPS: usize = 200;

pub struct Pendulum {
    th: f64,
    thdot: f64,
}

fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Pendulum {
    pub fn reset(rng: &mut Rng) -> Self {
        Pendulum {
            th: PI * (2.0 * rng.uniform() - 1.0),
            thdot: 2.0 * rng.uniform() - 1.0,
        }
    }

    pub fn observation(&self) -> [f64; 3] {
        [self.th.cos(), self.th.sin(), self.thdot]
    }

    /// One step under torque `u`; returns the reward.
    pub fn step(&mut self, u: f64) -> f64 {
        let (g, m, l, dt) = (10.0, 1.0, 1.0, 0.05);
        let u = u.clamp(-MAX_TORQUE, MAX_TORQUE);
        let cost = angle_normalize(self.th).powi(2) + 0.1 * self.thdot.powi(2) + 0.001 * u * u;
        let thdot = self.thdot + (3.0 * g / (2.0 * l) * self.th.sin() + 3.0 / (m * l * l) * u) * dt;
        self.thdot = thdot.clamp(-8.0, 8.0);
        self.th += self.thdot * dt;
        -cost
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sac::learner::Sac;
    use crate::sac::settings::SacSettings;

    #[test]
    fn dynamics_match_gymnasium_by_hand() {
        let mut p = Pendulum {
            th: 0.5,
            thdot: -1.0,
        };
        let r = p.step(3.0); // clipped to 2
        assert!((r + (0.25 + 0.1 + 0.004)).abs() < 1e-12);
        let thdot = -1.0 + (15.0 * 0.5f64.sin() + 3.0 * 2.0) * 0.05;
        assert!((p.thdot - thdot).abs() < 1e-12 && (p.th - (0.5 + thdot * 0.05)).abs() < 1e-12);
        assert!((angle_normalize(3.0 * PI) + PI).abs() < 1e-12);
        let mut fast = Pendulum {
            th: 0.0,
            thdot: 7.9,
        };
        fast.step(2.0);
        assert_eq!(fast.thdot, 8.0);
    }

    /// Episode returns of `episodes` episodes of SAC learning, one update per step.
    fn learn(settings: SacSettings, seed: u64, episodes: usize) -> Vec<f64> {
        let mut sac = Sac::new(3, 1, settings, seed).unwrap();
        let mut env_rng = Rng::new(seed, 1234);
        let mut returns = Vec::new();
        for _ in 0..episodes {
            let mut env = Pendulum::reset(&mut env_rng);
            let mut ret = 0.0;
            for t in 0..EPISODE_STEPS {
                let s = env.observation();
                let a = sac.act(&s, true).unwrap();
                let r = env.step(a[0]);
                ret += r;
                let truncated = t + 1 == EPISODE_STEPS;
                sac.observe(&s, &a, r, &env.observation(), false, truncated)
                    .unwrap();
                for _ in 0..sac.settings().updates_per_step {
                    if sac.can_update() {
                        sac.update().unwrap();
                    }
                }
            }
            returns.push(ret);
        }
        returns
    }

    /// Small networks and minibatches, so that the test takes seconds: measured returns of the last
    /// 10 of 40 episodes -141, -169 and -147 for seeds 0, 1, 2 (x86-64, AVX-512; about 4 s each on
    /// a shared core).
    fn pendulum_settings() -> SacSettings {
        SacSettings {
            actor_hidden: vec![32, 32],
            critic_hidden: vec![32, 32],
            batch_size: 64,
            actor_lr: 1e-3, // rl-zoo3's Pendulum-v1 SAC
            critic_lr: 1e-3,
            alpha_lr: 1e-3,
            learning_starts: 500,
            action_bound: MAX_TORQUE,
            ..SacSettings::default()
        }
    }

    /// Random actions (the first 500 steps) and the untrained policy score about -1200 an
    /// episode; a policy that holds the pendulum up, about -150.
    fn assert_learns(returns: &[f64]) {
        let mean = |r: &[f64]| r.iter().sum::<f64>() / r.len() as f64;
        let (first, last) = (mean(&returns[..5]), mean(&returns[30..]));
        assert!(
            first < -800.0,
            "the first 5 episodes already scored {first:.0}: {returns:.0?}"
        );
        assert!(
            last > -400.0,
            "the last 10 of 40 episodes scored {last:.0}: {returns:.0?}"
        );
    }

    #[test]
    fn crossq_learns_pendulum() {
        // CrossQ's settings (Bhatt et al. 2024; SBX's defaults): Adam's beta1 0.5, the actor
        // every 3 critic updates, no target critics, at the sizes above. Measured returns of the
        // last 10 of 40 episodes -142, -168 and -132 for seeds 0, 1, 2 (AMD EPYC, AVX2; about
        // 2 s each beside two training runs).
        let settings = SacSettings {
            batch_norm: true,
            adam_beta1: 0.5,
            actor_every: 3,
            ..pendulum_settings()
        };
        assert_learns(&learn(settings, 0, 40));
    }

    #[test]
    fn sac_learns_pendulum() {
        assert_learns(&learn(pendulum_settings(), 0, 40));
    }
}
