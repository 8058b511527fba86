//! The registry of the learning algorithms: one row each, naming the algorithm, saying what it
//! is and how its learner is built. Its settings are the rows of [`crate::settings::TABLE`]
//! that give it a default.
use crate::bac::Bac;
use crate::error::{Error, Result};
use crate::learner::{Build, Learner};
use crate::replay::{Olpomdp, Replaying, ReplayingBac, ReplayingQac};
use crate::sac::adapter::SacLearner;
use crate::settings::{self, Setting, Settings};
use std::fmt;

/// One algorithm: a row of [`REGISTRY`].
pub struct Entry {
    pub name: &'static str,
    /// what it is, in one line
    pub doc: &'static str,
    /// whether it learns by replaying a database in `learn` (else sequentially, in `observe`)
    pub replays: bool,
    /// its learner, for the sizes and settings of a [`Build`]
    pub build: fn(&mut Build) -> Result<Box<dyn Learner>>,
}

/// Every algorithm felis implements.
pub static REGISTRY: &[Entry] = &[
    Entry {
        name: "bac",
        doc: "the Basic Actor-Critic, sequential (Algorithm 1)",
        replays: false,
        build: Bac::build,
    },
    Entry {
        name: "replaying-bac",
        doc: "the Basic Actor-Critic with experience replay (Algorithm 3)",
        replays: true,
        build: Replaying::<ReplayingBac>::build,
    },
    Entry {
        name: "olpomdp",
        doc: "OLPOMDP (Baxter and Bartlett's online policy gradient) in the replay engine",
        replays: true,
        build: Replaying::<Olpomdp>::build,
    },
    Entry {
        name: "replaying-qac",
        doc: "a critic of state and action Q(s, a; v) with SARSA differences in the replay engine (chi = 1 in eq. (6))",
        replays: true,
        build: Replaying::<ReplayingQac>::build,
    },
    Entry {
        name: "sac",
        doc: "Soft Actor-Critic with twin critics and a tuned temperature (Haarnoja et al. 2018), f32 minibatches; DroQ's dropout and LayerNorm as options",
        replays: true,
        build: SacLearner::build,
    },
];

/// A learning algorithm: a handle on its row of [`REGISTRY`].
#[derive(Clone, Copy)]
pub struct Algorithm(&'static Entry);

impl Algorithm {
    /// Every algorithm, in the registry's order.
    pub fn all() -> impl Iterator<Item = Algorithm> {
        REGISTRY.iter().map(Algorithm)
    }

    pub fn parse(name: &str) -> Result<Self> {
        Self::all().find(|a| a.name() == name).ok_or_else(|| {
            let names: Vec<&str> = Self::all().map(|a| a.name()).collect();
            Error::Setting(format!(
                "unknown algorithm '{name}'; choose one of: {}",
                names.join(", ")
            ))
        })
    }

    pub fn name(self) -> &'static str {
        self.0.name
    }

    pub fn doc(self) -> &'static str {
        self.0.doc
    }

    /// Whether the algorithm learns by replaying a database (Algorithm 2) or sequentially.
    pub fn replays(self) -> bool {
        self.0.replays
    }

    /// Its settings: the rows of the settings table with a default for it.
    pub fn settings(self) -> impl Iterator<Item = &'static Setting> + Clone {
        settings::rows_of(self.name())
    }

    /// The names of its settings.
    pub fn keys(self) -> Vec<&'static str> {
        self.settings().map(|s| s.name).collect()
    }

    pub(crate) fn build(self, b: &mut Build) -> Result<Box<dyn Learner>> {
        (self.0.build)(b)
    }
}

// The registry's side of the settings: the table ([`settings`]) names its algorithms and
// imports none of them, so the handle on an algorithm is given and taken here.
impl Settings {
    /// The paper's settings for `algorithm`.
    pub fn paper(algorithm: Algorithm) -> Settings {
        Settings::paper_of(algorithm.name())
    }

    pub fn algorithm(&self) -> Algorithm {
        Algorithm::parse(self.algorithm_name())
            .expect("settings are of an algorithm in the registry")
    }
}

impl PartialEq for Algorithm {
    fn eq(&self, other: &Self) -> bool {
        self.name() == other.name()
    }
}

impl Eq for Algorithm {}

impl fmt::Debug for Algorithm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Algorithm({:?})", self.name())
    }
}

impl fmt::Display for Algorithm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_and_are_unique() {
        let mut names: Vec<&str> = Algorithm::all().map(|a| a.name()).collect();
        for a in Algorithm::all() {
            assert_eq!(Algorithm::parse(a.name()).unwrap(), a);
        }
        names.sort();
        names.dedup();
        assert_eq!(names.len(), REGISTRY.len());
        let err = Algorithm::parse("ppo").unwrap_err().to_string();
        assert!(err.contains("replaying-bac"), "{err}");
    }
}
