//! SAC as one of the agent's learners: the [`Learner`] the agent drives, built from the rows of
//! the settings table that give `sac` a default. The update ratio is the replay count of the
//! other learners: `learn` runs up to `updates_per_step` updates (what the simulated clock asks),
//! or as many as fit before the deadline (the real-time clock).
use super::{Sac, SacSettings};
use crate::codec::{corrupt, Reader, Writer};
use crate::error::Result;
use crate::input::{self, Precision};
use crate::kernels::Simd;
use crate::learner::{
    check_stored, ActingPolicy, Build, Learner, MeanActor, ReplayStats, Transition,
};
use crate::network::Mlp;
use crate::policy::Gaussian;
use crate::rng::Rng;
use crate::settings::Settings;
use std::time::Instant;

/// The SAC learner inside an [`crate::Agent`].
#[derive(Clone, Debug)]
pub struct SacLearner {
    sac: Box<Sac>,
    /// the last deterministic action, which `mean_action` lends out
    mean: Vec<f64>,
    /// set when an update diverged: the agent then refuses to go on
    diverged: bool,
}

impl SacLearner {
    /// The learner's settings from the agent's, for actions of `act_dim` values (the table's
    /// target entropy is per action dimension): what it is built, and its record read, with.
    pub fn settings_of(settings: &Settings, act_dim: usize) -> SacSettings {
        let mut s = SacSettings::from_table(settings);
        s.target_entropy = Some(settings.value("target_entropy") * act_dim as f64);
        s
    }

    /// A SAC learner of `b`'s sizes and settings, seeded from `b.init` (one draw of it).
    pub fn build(b: &mut Build) -> Result<Box<dyn Learner>> {
        let settings = Self::settings_of(b.settings, b.act_dim);
        // Each parameter is 4 bytes of the checkpoint (more with targets and Adam's moments).
        let parameters = Sac::parameters_for(b.obs_dim, b.act_dim, &settings)?;
        check_stored(b, parameters as f64, 4.0)?;
        let seed = b.init.next_u64();
        let sac = Sac::new(b.obs_dim, b.act_dim, settings, seed)?;
        Ok(Box::new(SacLearner {
            sac: Box::new(sac),
            mean: vec![0.0; b.act_dim],
            diverged: false,
        }))
    }
}

/// A vector of NaNs where the learner refused input the agent had already checked: the agent
/// then reports divergence rather than a panic.
fn or_nan(v: Result<Vec<f64>>, n: usize) -> Vec<f64> {
    v.unwrap_or_else(|_| vec![f64::NAN; n])
}

impl Learner for SacLearner {
    /// tanh(mu(s)) times the action bound: the deterministic action.
    fn mean_action(&mut self, _simd: Simd, state: &[f64]) -> &[f64] {
        self.mean = or_nan(self.sac.act(state, false), self.mean.len());
        &self.mean
    }
    /// Uniform actions for the first `learning_starts` steps, then tanh(mu + sigma eps), from
    /// the learner's own exploration stream (the log-density is not needed: 0).
    fn sample(&mut self, state: &[f64], _mean: &[f64], _rng: &mut Rng, action: &mut [f64]) -> f64 {
        action.copy_from_slice(&or_nan(self.sac.act(state, true), action.len()));
        0.0
    }
    fn acting_policy(&self) -> Box<dyn ActingPolicy> {
        Box::new(self.sac.acting_policy())
    }
    fn exploration_stream(&mut self) -> Option<&mut Rng> {
        Some(self.sac.explore_rng_mut())
    }
    /// Stores the transition in the replay buffer (a time limit bootstraps, a terminal not).
    /// The agent has checked the transition; a refusal would leave the learner unsound, so it
    /// counts as divergence.
    fn observe(&mut self, _simd: Simd, t: &Transition) {
        use crate::database::End;
        let terminal = t.end == End::Terminal;
        let truncated = t.end == End::Truncated;
        let stored = self.sac.observe(
            t.state,
            t.action,
            t.reward,
            t.next_state,
            terminal,
            truncated,
        );
        self.diverged |= stored.is_err();
    }
    /// Transitions keep their own next states: a cut trial changes nothing.
    fn cut_trial(&mut self) {}
    fn replays_due(&self, _steps: u64) -> u64 {
        if self.sac.can_update() {
            self.sac.settings().updates_per_step as u64
        } else {
            0
        }
    }
    /// Up to `n` gradient updates, stopping at `deadline`; `replays` counts them. An update
    /// whose step was refused ends the call with its error (the parameters stay finite); one
    /// that left them non-finite all the same marks the learner diverged.
    fn learn(
        &mut self,
        _simd: Simd,
        n: u64,
        deadline: Option<Instant>,
        _rng: &mut Rng,
        stats: &mut ReplayStats,
    ) -> Result<()> {
        for _ in 0..n {
            if self.diverged
                || !self.sac.can_update()
                || deadline.is_some_and(|d| Instant::now() >= d)
            {
                break;
            }
            match self.sac.update() {
                Ok(_) => stats.replays += 1,
                Err(e) if self.sac.is_finite() => return Err(e),
                Err(_) => self.diverged = true,
            }
        }
        Ok(())
    }
    fn precision(&self) -> Precision {
        input::F32
    }
    fn step_sizes(&self) -> &'static str {
        "actor_lr / critic_lr or updates_per_step"
    }
    fn gaussian_actor(&self) -> Option<(&Mlp, &Gaussian)> {
        None
    }
    fn mean_actor(&self) -> Option<MeanActor> {
        Some(self.sac.mean_actor())
    }
    fn value(&self, _simd: Simd, _state: &[f64]) -> Option<f64> {
        None
    }
    fn n_parameters(&self) -> usize {
        self.sac.n_parameters()
    }
    fn is_finite(&self, _simd: Simd) -> bool {
        !self.diverged && self.sac.is_finite()
    }
    fn database_len(&self) -> usize {
        self.sac.buffer_len()
    }
    fn write(&self, w: &mut Writer) {
        w.u64(self.diverged as u64);
        self.sac.encode(w);
    }
    /// The record must be of the learner the agent's header built: its shapes (and, before
    /// format 5, its settings) are compared before anything is sized by them. Its settings are
    /// the agent's, which [`SacLearner::build`] made this learner's.
    fn read(&mut self, r: &mut Reader, steps: u64) -> Result<()> {
        let diverged = r.u64()? != 0;
        // What `build` gave this learner from the agent's settings (the checkpoint's, by name).
        let settings = self.sac.settings().clone();
        let (obs_dim, act_dim) = Sac::decode_header(r, &settings)?;
        let agent = (self.sac.obs_dim(), self.sac.act_dim());
        if (obs_dim, act_dim) != agent {
            return Err(corrupt(&format!(
                "its SAC learner is of {obs_dim}x{act_dim}, the agent of {}x{}",
                agent.0, agent.1
            )));
        }
        // The agent's sizes and settings, which were built.
        let mut sac = Sac::new(obs_dim, act_dim, settings, 0)?;
        sac.decode_state(r)?;
        if sac.steps() != steps {
            return Err(corrupt(&format!(
                "its SAC learner has seen {} steps, the agent {steps}",
                sac.steps()
            )));
        }
        *self.sac = sac;
        self.diverged = diverged;
        Ok(())
    }
    fn clone_box(&self) -> Box<dyn Learner> {
        Box::new(self.clone())
    }
}
