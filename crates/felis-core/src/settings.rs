//! The learners' settings, with the paper's values as defaults, in one place.
use crate::error::{Error, Result};
use std::fmt;

/// The learning algorithms felis implements.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Algorithm {
    /// The Basic Actor-Critic, sequential (Algorithm 1).
    Bac,
    /// The Basic Actor-Critic with experience replay (Algorithm 3).
    ReplayingBac,
    /// OLPOMDP (Baxter and Bartlett's online policy gradient) in the replay engine (Algorithm 2).
    Olpomdp,
    /// An actor-critic with a critic of state and action, Q(s, a; v), and SARSA temporal
    /// differences, in the replay engine: the chi = 1 case of eq. (6).
    ReplayingQac,
}

impl Algorithm {
    pub const ALL: [Algorithm; 4] = [
        Algorithm::Bac,
        Algorithm::ReplayingBac,
        Algorithm::Olpomdp,
        Algorithm::ReplayingQac,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Bac => "bac",
            Algorithm::ReplayingBac => "replaying-bac",
            Algorithm::Olpomdp => "olpomdp",
            Algorithm::ReplayingQac => "replaying-qac",
        }
    }

    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|a| a.name() == name)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|a| a.name()).collect();
                Error::Setting(format!(
                    "unknown algorithm '{name}'; choose one of: {}",
                    names.join(", ")
                ))
            })
    }

    /// Whether the algorithm learns by replaying a database (Algorithm 2) or sequentially.
    pub fn replays(self) -> bool {
        self != Algorithm::Bac
    }

    /// The names of this algorithm's settings.
    pub fn keys(self) -> &'static [&'static str] {
        match self {
            Algorithm::Bac => &[
                "actor_hidden",
                "critic_hidden",
                "sigma",
                "beta_theta",
                "beta_v",
                "gamma",
                "lambda",
            ],
            Algorithm::ReplayingBac | Algorithm::ReplayingQac => &[
                "actor_hidden",
                "critic_hidden",
                "sigma",
                "beta_theta",
                "beta_v",
                "gamma",
                "alpha",
                "rho",
                "database_size",
                "c0",
                "c1",
                "b",
            ],
            Algorithm::Olpomdp => &[
                "actor_hidden",
                "sigma",
                "beta_theta",
                "alpha",
                "rho",
                "database_size",
                "c0",
                "c1",
                "b",
            ],
        }
    }
}

impl fmt::Display for Algorithm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// All settings of all learners; each algorithm reads those its [`Algorithm::keys`] name.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// M^A: arctan units of the actor's hidden layer.
    pub actor_hidden: usize,
    /// M^C: arctan units of the critic's hidden layer.
    pub critic_hidden: usize,
    /// Standard deviation of the Gaussian policy, C = sigma^2 I.
    pub sigma: f64,
    /// Actor step size beta^theta (a constant, as in the paper).
    pub beta_theta: f64,
    /// Critic step size beta^v.
    pub beta_v: f64,
    /// Discount factor gamma.
    pub gamma: f64,
    /// Trace decay lambda (BAC only; in replay rho plays its role).
    pub lambda: f64,
    /// N: the database keeps the N most recent transitions.
    pub database_size: usize,
    /// alpha of the replayed sum (equal to gamma in Replaying BAC).
    pub alpha: f64,
    /// rho of K ~ Geom(rho).
    pub rho: f64,
    /// c0 of nu(t) = min(c0, c1 t): replays per step at full intensity.
    pub c0: usize,
    /// c1 of nu(t) = min(c0, c1 t): the ramp at the start of a run.
    pub c1: f64,
    /// b > 1 caps the cumulative product of density ratios.
    pub b: f64,
}

impl Settings {
    /// Every setting's name, in a fixed order (the checkpoint's).
    pub const KEYS: [&'static str; 13] = [
        "actor_hidden",
        "critic_hidden",
        "sigma",
        "beta_theta",
        "beta_v",
        "gamma",
        "lambda",
        "database_size",
        "alpha",
        "rho",
        "c0",
        "c1",
        "b",
    ];

    /// The paper's settings for `algorithm` (section 4; b and OLPOMDP's step size are ours).
    pub fn paper(algorithm: Algorithm) -> Settings {
        let replaying = Settings {
            actor_hidden: 80,
            critic_hidden: 160,
            sigma: 5.0,
            beta_theta: 2.1e-5,
            beta_v: 2.1e-5,
            gamma: 0.99,
            lambda: 0.9,
            database_size: 30_000,
            alpha: 0.99,
            rho: 0.9,
            c0: 30,
            c1: 0.3,
            b: 3.0,
        };
        match algorithm {
            Algorithm::Bac => Settings {
                beta_theta: 5e-5,
                beta_v: 5e-5,
                ..replaying
            },
            Algorithm::ReplayingBac | Algorithm::Olpomdp | Algorithm::ReplayingQac => replaying,
        }
    }

    pub fn get(&self, key: &str) -> Option<f64> {
        Some(match key {
            "actor_hidden" => self.actor_hidden as f64,
            "critic_hidden" => self.critic_hidden as f64,
            "sigma" => self.sigma,
            "beta_theta" => self.beta_theta,
            "beta_v" => self.beta_v,
            "gamma" => self.gamma,
            "lambda" => self.lambda,
            "database_size" => self.database_size as f64,
            "alpha" => self.alpha,
            "rho" => self.rho,
            "c0" => self.c0 as f64,
            "c1" => self.c1,
            "b" => self.b,
            _ => return None,
        })
    }

    /// Sets one setting of `algorithm`, refusing keys the algorithm does not have.
    pub fn set(&mut self, algorithm: Algorithm, key: &str, value: f64) -> Result<()> {
        if !algorithm.keys().contains(&key) {
            let hint = if key == "lambda" {
                " (replay has no lambda: rho plays its role, alpha rho matching gamma lambda)"
                    .to_string()
            } else if self.get(key).is_some() {
                String::new()
            } else {
                format!("; its settings are: {}", algorithm.keys().join(", "))
            };
            return Err(Error::Setting(format!(
                "'{key}' is not a setting of {algorithm}{hint}"
            )));
        }
        let whole = |min: f64| -> Result<usize> {
            if value.is_finite() && value.fract() == 0.0 && value >= min && value <= 1e12 {
                Ok(value as usize)
            } else {
                Err(Error::Setting(format!(
                    "{key} must be a whole number >= {min} (got {value})"
                )))
            }
        };
        match key {
            "actor_hidden" => self.actor_hidden = whole(1.0)?,
            "critic_hidden" => self.critic_hidden = whole(1.0)?,
            "database_size" => self.database_size = whole(1.0)?,
            "c0" => self.c0 = whole(0.0)?,
            "sigma" => self.sigma = value,
            "beta_theta" => self.beta_theta = value,
            "beta_v" => self.beta_v = value,
            "gamma" => self.gamma = value,
            "lambda" => self.lambda = value,
            "alpha" => self.alpha = value,
            "rho" => self.rho = value,
            "c1" => self.c1 = value,
            "b" => self.b = value,
            _ => unreachable!("every key of Algorithm::keys is handled"),
        }
        self.validate(algorithm)
    }

    /// Checks every setting `algorithm` uses.
    pub fn validate(&self, algorithm: Algorithm) -> Result<()> {
        for &key in algorithm.keys() {
            let v = self.get(key).expect("known key");
            let ok = match key {
                "sigma" => v > 0.0,
                "beta_theta" | "beta_v" | "c1" => v >= 0.0,
                "gamma" | "rho" => (0.0..1.0).contains(&v),
                "lambda" | "alpha" => (0.0..=1.0).contains(&v),
                "b" => v > 1.0,
                "actor_hidden" | "critic_hidden" | "database_size" => v >= 1.0,
                _ => v >= 0.0,
            };
            if !(ok && v.is_finite()) {
                let rule = match key {
                    "sigma" => "a finite number > 0",
                    "beta_theta" | "beta_v" | "c1" => "a finite number >= 0",
                    "gamma" | "rho" => "in [0, 1)",
                    "lambda" | "alpha" => "in [0, 1]",
                    "b" => "a finite number > 1 (it caps the cumulative density ratio)",
                    _ => "a whole number >= 1",
                };
                return Err(Error::Setting(format!("{key} must be {rule} (got {v})")));
            }
        }
        Ok(())
    }

    /// nu(t) = min(c0, floor(c1 t)) replays after the t-th step [floor: ours]. The tiny
    /// relative nudge keeps products such as 0.3 * 30 = 8.999... from rounding down a whole step.
    pub fn replays_per_step(&self, t: u64) -> u64 {
        let ramp = (self.c1 * t as f64 * (1.0 + 1e-12)).floor();
        ramp.min(self.c0 as f64) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_defaults_are_the_papers() {
        let r = Settings::paper(Algorithm::ReplayingBac);
        assert_eq!((r.actor_hidden, r.critic_hidden, r.sigma), (80, 160, 5.0));
        assert_eq!(
            (r.beta_theta, r.beta_v, r.database_size),
            (2.1e-5, 2.1e-5, 30_000)
        );
        assert_eq!(
            (r.gamma, r.alpha, r.rho, r.c0, r.c1),
            (0.99, 0.99, 0.9, 30, 0.3)
        );
        let b = Settings::paper(Algorithm::Bac);
        assert_eq!(
            (b.beta_theta, b.beta_v, b.gamma, b.lambda),
            (5e-5, 5e-5, 0.99, 0.9)
        );
        for a in Algorithm::ALL {
            Settings::paper(a).validate(a).unwrap();
            assert_eq!(Algorithm::parse(a.name()).unwrap(), a);
        }
    }

    #[test]
    fn nonsense_is_refused_with_a_reason() {
        let a = Algorithm::ReplayingBac;
        let mut s = Settings::paper(a);
        for (key, bad) in [
            ("sigma", 0.0),
            ("sigma", f64::NAN),
            ("rho", 1.0),
            ("rho", -0.1),
            ("b", 1.0),
            ("database_size", 0.0),
            ("database_size", 2.5),
            ("c0", -1.0),
            ("gamma", 1.0),
        ] {
            let mut t = s.clone();
            let err = t.set(a, key, bad).unwrap_err().to_string();
            assert!(err.starts_with(key), "{key}={bad}: {err}");
        }
        assert!(s
            .set(a, "lambda", 0.9)
            .unwrap_err()
            .to_string()
            .contains("rho"));
        assert!(s
            .set(a, "nonsense", 1.0)
            .unwrap_err()
            .to_string()
            .contains("database_size"));
        assert!(Algorithm::parse("ppo").is_err());
    }

    #[test]
    fn every_key_is_listed_once() {
        let s = Settings::paper(Algorithm::Bac);
        for key in Settings::KEYS {
            assert!(s.get(key).is_some(), "{key}");
        }
        let mut sorted = Settings::KEYS.to_vec();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), Settings::KEYS.len());
        for a in Algorithm::ALL {
            assert!(a.keys().iter().all(|k| Settings::KEYS.contains(k)));
        }
    }

    #[test]
    fn nu_ramps_then_saturates() {
        let s = Settings::paper(Algorithm::ReplayingBac);
        assert_eq!(s.replays_per_step(1), 0);
        assert_eq!(s.replays_per_step(4), 1);
        assert_eq!(s.replays_per_step(30), 9);
        assert_eq!(s.replays_per_step(100), 30);
        assert_eq!(s.replays_per_step(1_000_000), 30);
    }
}
