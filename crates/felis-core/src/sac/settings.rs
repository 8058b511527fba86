//! The settings of the SAC learner as one typed struct, built from the settings table.
use crate::codec::Reader;
#[cfg(test)]
use crate::codec::Writer;
use crate::error::{Error, Result};
use crate::settings::{self, Settings};

/// Settings of [`Sac`](super::learner::Sac), typed: hidden widths per layer, counts as counts.
/// [`Default`] and [`SacSettings::from_table`] take them from the rows of the settings table
/// ([`crate::settings::TABLE`]) that give `sac` a default, where each default's source is stated
/// (Stable-Baselines3's SAC with rl-zoo3's HalfCheetah hyperparameters); DroQ's and CrossQ's
/// are the Python package's presets of the same names.
///
/// The settings the learner reads everywhere have typed fields; any other SAC setting the learner
/// reads by name from `table` ([`SacSettings::value`]): a new one is a row of the table and its
/// use, checked by [`SacSettings::validate`] against its row and carried by the agent's checkpoint
/// with the agent's settings (by name), so that neither this struct nor the checkpoint format
/// changes.
///
/// `updates_per_step` is the update ratio of the simulated clock: the caller runs that many
/// [`update`](super::learner::Sac::update)s per environment step (in the real-time clock, as many
/// as fit before the deadline, at most that many).
#[derive(Clone, Debug, PartialEq)]
pub struct SacSettings {
    /// Hidden layer widths of the actor.
    pub actor_hidden: Vec<usize>,
    /// Hidden layer widths of each of the twin critics.
    pub critic_hidden: Vec<usize>,
    /// Transitions per minibatch.
    pub batch_size: usize,
    pub actor_lr: f64,
    pub critic_lr: f64,
    /// Adam's learning rate for log alpha.
    pub alpha_lr: f64,
    /// Discount factor.
    pub gamma: f64,
    /// Polyak averaging rate of the target critics.
    pub tau: f64,
    /// Critic updates per environment step (the update-to-data ratio).
    pub updates_per_step: usize,
    /// The actor and alpha update once every this many critic updates.
    pub actor_every: usize,
    /// Transitions acted by uniform random actions, and observed, before updates may start.
    pub learning_starts: u64,
    /// The replay buffer keeps this many most recent transitions.
    pub buffer_size: usize,
    /// The entropy temperature alpha at the start.
    pub initial_alpha: f64,
    /// The entropy alpha is tuned toward; `None` means `-act_dim`.
    pub target_entropy: Option<f64>,
    /// Dropout probability in the critics' hidden layers (0 = none).
    pub dropout: f64,
    /// LayerNorm in the critics' hidden layers.
    pub layer_norm: bool,
    /// CrossQ (Bhatt et al. 2024): batch renormalisation in the actor and the critics, the
    /// critics' targets from the critics themselves in one joint batch, no target critics
    /// (`tau` unused).
    pub batch_norm: bool,
    /// Adam's beta1 for the actor, the critics and the temperature.
    pub adam_beta1: f64,
    /// Actions are `tanh(.) * action_bound` in the caller's units.
    pub action_bound: f64,
    /// The agent's settings these were built from (the table's defaults for `sac` otherwise):
    /// where the settings without a typed field are read.
    pub table: Settings,
}

impl Default for SacSettings {
    /// The table's defaults for `sac`, with the target entropy left to `-act_dim`.
    fn default() -> Self {
        SacSettings::from_table(&Settings::paper_of("sac"))
    }
}

/// The most hidden layers, and units in one, of a SAC network: with states and actions of at
/// most [`super::learner::MAX_DIM`] values, no size of the learner overflows a count.
pub const MAX_LAYERS: usize = 64;
pub const MAX_WIDTH: usize = 65_536;

fn bad(msg: String) -> Error {
    Error::Setting(msg)
}

impl SacSettings {
    /// The learner's settings from the agent's (the table's names; widths repeat per layer;
    /// `target_entropy` is per action dimension there, so it is set where the action size is
    /// known).
    pub fn from_table(s: &Settings) -> SacSettings {
        let layers = s.count("hidden_layers");
        SacSettings {
            actor_hidden: vec![s.count("actor_hidden"); layers],
            critic_hidden: vec![s.count("critic_hidden"); layers],
            batch_size: s.count("batch_size"),
            actor_lr: s.value("actor_lr"),
            critic_lr: s.value("critic_lr"),
            alpha_lr: s.value("alpha_lr"),
            gamma: s.value("gamma"),
            tau: s.value("tau"),
            updates_per_step: s.count("updates_per_step"),
            actor_every: s.count("actor_every"),
            learning_starts: s.count("learning_starts") as u64,
            buffer_size: s.count("database_size"),
            initial_alpha: s.value("initial_alpha"),
            target_entropy: None,
            dropout: s.value("dropout"),
            layer_norm: s.value("layer_norm") != 0.0,
            batch_norm: s.value("batch_norm") != 0.0,
            adam_beta1: s.value("adam_beta1"),
            action_bound: s.value("action_bound"),
            table: s.clone(),
        }
    }

    /// A setting of `sac` without a typed field, by its name in the table.
    pub fn value(&self, name: &str) -> f64 {
        self.table.value(name)
    }

    /// Checks every setting; the error names the setting, its value and the range it must be in.
    pub fn validate(&self) -> Result<()> {
        for (name, widths) in [
            ("actor_hidden", &self.actor_hidden),
            ("critic_hidden", &self.critic_hidden),
        ] {
            let layers = 1..=MAX_LAYERS;
            if !layers.contains(&widths.len()) || widths.iter().any(|&w| w == 0 || w > MAX_WIDTH) {
                return Err(bad(format!(
                    "sac setting {name} = {widths:?}: give 1 to {MAX_LAYERS} hidden widths, each 1 to {MAX_WIDTH} (e.g. [256, 256])"
                )));
            }
        }
        // Each value by its row of the settings table, where the ranges are stated: every setting
        // of the table, then the typed fields (which a caller may have set apart from it).
        self.table
            .validate()
            .map_err(|e| bad(format!("sac setting {e}")))?;
        let rows = [
            ("batch_size", self.batch_size as f64),
            ("updates_per_step", self.updates_per_step as f64),
            ("actor_every", self.actor_every as f64),
            ("database_size", self.buffer_size as f64),
            ("learning_starts", self.learning_starts as f64),
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("alpha_lr", self.alpha_lr),
            ("gamma", self.gamma),
            ("tau", self.tau),
            ("initial_alpha", self.initial_alpha),
            ("dropout", self.dropout),
            ("adam_beta1", self.adam_beta1),
            ("action_bound", self.action_bound),
        ];
        for (name, v) in rows {
            let row = settings::setting(name).expect("a row of the settings table");
            row.check(v).map_err(|e| bad(format!("sac setting {e}")))?;
        }
        // What the table cannot say: its gamma is also the f64 learners', and the target entropy
        // there is per action dimension.
        if self.gamma as f32 >= 1.0 {
            return Err(bad(format!(
                "sac setting gamma = {}: it rounds to 1 in f32 (the learner's precision); it must be at most 0.9999999",
                self.gamma
            )));
        }
        if let Some(h) = self
            .target_entropy
            .filter(|h| !h.is_finite() || h.abs() > f32::MAX as f64)
        {
            return Err(bad(format!(
                "sac setting target_entropy = {h}: give a finite number within f32's range, or none for -act_dim"
            )));
        }
        Ok(())
    }

    /// The settings by position, as the SAC learner's record held them before format 5 (which
    /// takes them from the agent's settings, by name): what [`decode_positional`] reads.
    ///
    /// [`decode_positional`]: Self::decode_positional
    #[cfg(test)]
    pub(crate) fn encode_positional(&self, w: &mut Writer) {
        for widths in [&self.actor_hidden, &self.critic_hidden] {
            w.u64(widths.len() as u64);
            for &x in widths {
                w.u64(x as u64);
            }
        }
        for n in [
            self.batch_size,
            self.updates_per_step,
            self.actor_every,
            self.buffer_size,
        ] {
            w.u64(n as u64);
        }
        w.u64(self.learning_starts);
        for x in [
            self.actor_lr,
            self.critic_lr,
            self.alpha_lr,
            self.gamma,
            self.tau,
        ] {
            w.f64(x);
        }
        w.f64(self.initial_alpha);
        w.bool(self.target_entropy.is_some());
        w.f64(self.target_entropy.unwrap_or(0.0));
        w.f64(self.dropout);
        w.bool(self.layer_norm);
        w.f64(self.action_bound);
        w.bool(self.batch_norm);
        w.f64(self.adam_beta1);
    }

    /// Settings by position, as the SAC learner's record before format 5 held them, validated;
    /// `table` (the agent's settings) gives what that block does not hold.
    pub fn decode_positional(r: &mut Reader, table: &Settings) -> Result<Self> {
        let mut widths = || -> Result<Vec<usize>> {
            let n = r.size(MAX_LAYERS, "the number of hidden layers")?;
            (0..n).map(|_| r.usize()).collect()
        };
        let (actor_hidden, critic_hidden) = (widths()?, widths()?);
        let s = SacSettings {
            actor_hidden,
            critic_hidden,
            batch_size: r.usize()?,
            updates_per_step: r.usize()?,
            actor_every: r.usize()?,
            buffer_size: r.usize()?,
            learning_starts: r.u64()?,
            actor_lr: r.f64()?,
            critic_lr: r.f64()?,
            alpha_lr: r.f64()?,
            gamma: r.f64()?,
            tau: r.f64()?,
            initial_alpha: r.f64()?,
            target_entropy: {
                let some = r.bool()?;
                let h = r.f64()?;
                some.then_some(h)
            },
            dropout: r.f64()?,
            layer_norm: r.bool()?,
            action_bound: r.f64()?,
            batch_norm: false,
            adam_beta1: super::adam::BETA1,
            table: table.clone(),
        };
        // Format 4 added CrossQ's two settings; a record before it is plain SAC.
        let s = if r.version() >= 4 {
            SacSettings {
                batch_norm: r.bool()?,
                adam_beta1: r.f64()?,
                ..s
            }
        } else {
            s
        };
        s.validate()
            .map_err(|e| Error::Checkpoint(format!("a checkpoint with bad settings: {e}")))?;
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::Algorithm;

    /// Settings away from the defaults in counts, rates and switches.
    fn away_from_defaults() -> SacSettings {
        SacSettings {
            critic_hidden: vec![32, 16, 8],
            updates_per_step: 4,
            learning_starts: 123,
            dropout: 0.05,
            layer_norm: true,
            ..SacSettings::default()
        }
    }

    #[test]
    fn defaults_validate_and_bad_values_are_named() {
        SacSettings::default().validate().unwrap();
        away_from_defaults().validate().unwrap();
        let cases: Vec<(SacSettings, &str)> = vec![
            (
                SacSettings {
                    critic_hidden: vec![],
                    ..Default::default()
                },
                "critic_hidden",
            ),
            (
                SacSettings {
                    actor_hidden: vec![64, 0],
                    ..Default::default()
                },
                "actor_hidden",
            ),
            (
                SacSettings {
                    batch_size: 0,
                    ..Default::default()
                },
                "batch_size",
            ),
            (
                SacSettings {
                    updates_per_step: 0,
                    ..Default::default()
                },
                "updates_per_step",
            ),
            (
                SacSettings {
                    actor_every: 0,
                    ..Default::default()
                },
                "actor_every",
            ),
            (
                SacSettings {
                    buffer_size: 0,
                    ..Default::default()
                },
                "database_size",
            ),
            (
                SacSettings {
                    critic_lr: f64::NAN,
                    ..Default::default()
                },
                "critic_lr",
            ),
            (
                SacSettings {
                    actor_lr: -1.0,
                    ..Default::default()
                },
                "actor_lr",
            ),
            (
                SacSettings {
                    alpha_lr: 0.0,
                    ..Default::default()
                },
                "alpha_lr",
            ),
            (
                SacSettings {
                    gamma: 1.0,
                    ..Default::default()
                },
                "gamma",
            ),
            (
                SacSettings {
                    tau: 0.0,
                    ..Default::default()
                },
                "tau",
            ),
            (
                SacSettings {
                    initial_alpha: 0.0,
                    ..Default::default()
                },
                "initial_alpha",
            ),
            (
                SacSettings {
                    target_entropy: Some(f64::INFINITY),
                    ..Default::default()
                },
                "target_entropy",
            ),
            (
                SacSettings {
                    dropout: 1.0,
                    ..Default::default()
                },
                "dropout",
            ),
            (
                SacSettings {
                    action_bound: f64::INFINITY,
                    ..Default::default()
                },
                "action_bound",
            ),
        ];
        for (s, name) in cases {
            match s.validate() {
                Err(Error::Setting(m)) => assert!(m.contains(name), "{m} should name {name}"),
                other => panic!("{name}: {other:?}"),
            }
        }
    }

    #[test]
    fn values_past_what_f32_can_learn_with_are_refused_with_their_range() {
        // Each of these passed once and failed later: every action refused (action_bound), a
        // diverged first update (initial_alpha), steps or factors f32 rounds to 0 or 1.
        let mut table = Settings::paper(Algorithm::parse("sac").unwrap());
        for (name, value, range) in [
            ("action_bound", 1e39, "at most 1e6"),
            ("initial_alpha", 1e50, "from 1e-6 to 1e6"),
            ("initial_alpha", 1e-300, "from 1e-6 to 1e6"),
            ("actor_lr", 1e39, "from 1e-8 to 1"),
            ("critic_lr", 1e-300, "from 1e-8 to 1"),
            ("alpha_lr", 2.0, "from 1e-8 to 1"),
            ("tau", 1e-300, "from 1e-6 to 1"),
            ("dropout", 1.0 - 1e-12, "from 0 to 0.99"),
            ("adam_beta1", 1.0 - 1e-12, "from 0 to 0.999"),
        ] {
            let err = table.set(name, value).unwrap_err().to_string();
            assert!(
                err.contains(name) && err.contains(range),
                "{name} = {value}: {err}"
            );
            let mut s = SacSettings::from_table(&Settings::paper(table.algorithm()));
            match name {
                "action_bound" => s.action_bound = value,
                "initial_alpha" => s.initial_alpha = value,
                "actor_lr" => s.actor_lr = value,
                "critic_lr" => s.critic_lr = value,
                "alpha_lr" => s.alpha_lr = value,
                "tau" => s.tau = value,
                "dropout" => s.dropout = value,
                _ => s.adam_beta1 = value,
            }
            let err = s.validate().unwrap_err().to_string();
            assert!(
                err.contains(name) && err.contains(range),
                "{name} = {value}: {err}"
            );
        }
        // What the table cannot say: a gamma the f64 learners take, 1 in f32.
        table.set("gamma", 0.999_999_99).unwrap();
        let agent = crate::Agent::new(table, 3, 1, 0, crate::Simd::baseline());
        let err = agent.unwrap_err().to_string();
        assert!(err.contains("gamma") && err.contains("f32"), "{err}");
        let wide = SacSettings {
            target_entropy: Some(1e39),
            ..Default::default()
        };
        assert!(wide
            .validate()
            .unwrap_err()
            .to_string()
            .contains("target_entropy"));
        let mut ok = SacSettings::default();
        (ok.gamma, ok.action_bound, ok.initial_alpha) = (0.9999999, 1e6, 1e-6);
        ok.validate().unwrap();
    }

    #[test]
    fn round_trips() {
        for s in [
            away_from_defaults(),
            SacSettings {
                target_entropy: Some(-2.5),
                ..Default::default()
            },
        ] {
            let mut w = Writer::new();
            s.encode_positional(&mut w);
            let bytes = w.finish().unwrap();
            let mut r = Reader::open(&bytes).unwrap();
            assert_eq!(SacSettings::decode_positional(&mut r, &s.table).unwrap(), s);
            r.done().unwrap();
        }
    }
}
