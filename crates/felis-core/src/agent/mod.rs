//! The agent a control loop drives: `act`, `observe`, `learn`, around the learner of its
//! algorithm, on the caller's thread (the inline mode) or with the updates on a learner thread
//! of their own (the asynchronous mode, `agent/asynchronous.rs`). Its checkpoints' byte format
//! is `checkpoint`'s (`agent/checkpoint.rs`).
use crate::algorithms::Algorithm;
use crate::database::End;
use crate::error::{Error, Result};
use crate::kernels::Simd;
use crate::learner::{Build, Learner, ReplayStats, Transition};
use crate::network::Mlp;
use crate::policy::Gaussian;
use crate::rng::Rng;
use crate::settings::Settings;
use std::time::{Duration, Instant};

mod asynchronous;
mod away;
pub(crate) mod checkpoint;

pub use asynchronous::{PolicyAge, Progress, PUBLISH_EVERY};

/// The longest `learn` time budget, in seconds (about 32 years): longer ones would overflow the
/// clock; `None` is the way to ask for no limit.
pub const MAX_TIME_BUDGET: f64 = 1e9;

/// How long `learn` runs between two calls of its poll: short enough that a Ctrl-C is seen at
/// once by a person, long enough (thousands of replays) that polling costs nothing measurable.
pub const POLL_INTERVAL: Duration = Duration::from_millis(50);

/// The deadline `seconds` after `now`, for `learn`.
pub fn deadline_after(now: Instant, seconds: f64) -> Result<Instant> {
    let refuse = || {
        Error::Input(format!(
            "time_budget must be a number of seconds from 0 to {MAX_TIME_BUDGET:e} (about 32 years), got {seconds:?}; pass None for no time limit"
        ))
    };
    if !(0.0..=MAX_TIME_BUDGET).contains(&seconds) {
        return Err(refuse());
    }
    now.checked_add(Duration::from_secs_f64(seconds))
        .ok_or_else(refuse)
}

// Random streams of one seed: network initialisation, exploration noise, replay draws. Keeping
// exploration apart from replay makes the actions' noise independent of how many replays the
// real-time clock allowed.
const STREAM_INIT: u64 = 0;
const STREAM_ACT: u64 = 1;
const STREAM_REPLAY: u64 = 2;

/// What `act` drew, waiting for `observe` to complete the transition.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Pending {
    pub state: Vec<f64>,
    pub action: Vec<f64>,
    /// ln pi(a_t; s_t, theta_t), from the parameters at the moment of drawing
    pub logp: f64,
}

/// An actor-critic agent: the learner (its policy and what it learns), and the state of the run.
///
/// Inline (the default) every call runs on the caller's thread, and a run under the simulated
/// clock is reproducible bit for bit. [`start_learning`](Self::start_learning) moves the
/// learner to a thread of its own (the asynchronous mode, not reproducible: see
/// `agent::asynchronous`): `act` then answers from the newest published policy, `observe`
/// queues the transition, `learn` reports the thread's updates, the reads of the learner
/// ([`with_learner`](Self::with_learner), `values`, checkpoints) wait for an update boundary,
/// and [`gaussian_actor`](Self::gaussian_actor) and [`critic`](Self::critic) are `None`.
#[derive(Debug)]
pub struct Agent {
    pub(crate) settings: Settings,
    pub(crate) obs_dim: usize,
    pub(crate) act_dim: usize,
    pub(crate) seed: u64,
    pub(crate) simd: Simd,
    pub(crate) learner: Box<dyn Learner>,
    /// t: transitions observed over the whole run
    pub(crate) steps: u64,
    pub(crate) trials: u64,
    pub(crate) pending: Option<Pending>,
    /// s_{t+1} of the last transition while its trial goes on; the next act() should start there
    pub(crate) expected_state: Option<Vec<f64>>,
    pub(crate) act_rng: Rng,
    pub(crate) replay_rng: Rng,
    /// Learning diverged: the agent refuses to go on or to be saved (never checkpointed, as a
    /// diverged agent is never written).
    pub(crate) diverged: bool,
    /// The asynchronous mode's thread (`None`: inline); the learner is then with it, and
    /// `learner` a stand-in that only answers the caller's checks.
    pub(crate) worker: Option<asynchronous::Worker>,
}

/// An inline copy (of an asynchronous agent: as at its thread's next update boundary).
impl Clone for Agent {
    fn clone(&self) -> Self {
        self.inline_copy()
    }
}

/// The error of a learner that diverged: what to change, for its `step_sizes`.
fn diverged(step_sizes: &str) -> Error {
    Error::Diverged(format!(
        "learning diverged: the parameters or the sums of temporal differences are no longer finite; lower {step_sizes} or scale the rewards down, and restart from a checkpoint"
    ))
}

/// The error of a mean action that is not finite from sound parameters.
fn state_too_large(state: &[f64]) -> Error {
    Error::Input(format!(
        "the policy's mean action for this state is not finite although its parameters are: the state is too large for the networks' arithmetic (largest |value| {:e}); scale the states down",
        state.iter().fold(0.0f64, |m, x| m.max(x.abs()))
    ))
}

fn act_twice() -> Error {
    Error::Usage(
        "act() was called twice without observe(): after each exploring act(), call observe(reward, next_state, terminal, truncated)".into(),
    )
}

impl Agent {
    /// A fresh agent of `settings`' algorithm with the paper's initialisation, seeded by `seed`.
    pub fn new(
        settings: Settings,
        obs_dim: usize,
        act_dim: usize,
        seed: u64,
        simd: Simd,
    ) -> Result<Self> {
        Self::build(settings, obs_dim, act_dim, seed, simd, None)
    }

    /// [`new`](Self::new); decoding a checkpoint, `stored_bytes` are the bytes left in it,
    /// which must hold the learner's parameters ([`Build::stored_bytes`]).
    pub(crate) fn build(
        settings: Settings,
        obs_dim: usize,
        act_dim: usize,
        seed: u64,
        simd: Simd,
        stored_bytes: Option<usize>,
    ) -> Result<Self> {
        settings.validate()?;
        if obs_dim == 0 || act_dim == 0 {
            return Err(Error::Setting(format!(
                "obs_dim and act_dim must be >= 1 (got {obs_dim} and {act_dim})"
            )));
        }
        let mut init = Rng::new(seed, STREAM_INIT);
        let learner = settings.algorithm().build(&mut Build {
            obs_dim,
            act_dim,
            settings: &settings,
            init: &mut init,
            stored_bytes,
        })?;
        Ok(Agent {
            settings,
            obs_dim,
            act_dim,
            seed,
            simd,
            learner,
            steps: 0,
            trials: 0,
            pending: None,
            expected_state: None,
            act_rng: Rng::new(seed, STREAM_ACT),
            replay_rng: Rng::new(seed, STREAM_REPLAY),
            diverged: false,
            worker: None,
        })
    }

    pub fn algorithm(&self) -> Algorithm {
        self.settings.algorithm()
    }
    pub fn settings(&self) -> &Settings {
        &self.settings
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
    pub fn simd(&self) -> Simd {
        self.simd
    }
    /// t: transitions observed so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// Trials ended so far (a terminal or truncated transition ends one).
    pub fn trials(&self) -> u64 {
        self.trials
    }
    /// The arctan-perceptron actor and its Gaussian, for the learners that have them (`None` in
    /// the asynchronous mode: [`with_learner`](Self::with_learner) reads it there).
    pub fn gaussian_actor(&self) -> Option<(&Mlp, &Gaussian)> {
        self.learner.gaussian_actor()
    }
    /// The arctan-perceptron critic, for the learners that have one (`None` in the asynchronous
    /// mode, as `gaussian_actor`).
    pub fn critic(&self) -> Option<&Mlp> {
        self.learner.critic()
    }
    /// mu(s) of each of `states` (rows of obs_dim), as rows of act_dim: a batched read of the
    /// arctan-perceptron actor that leaves the agent as it is.
    pub fn mean_actions(&self, states: &[f64]) -> Result<Vec<f64>> {
        self.with_learner(|learner| {
            let (mlp, _) = learner.gaussian_actor().ok_or_else(|| {
                Error::Usage(format!(
                    "{} has no arctan-perceptron actor",
                    self.algorithm()
                ))
            })?;
            self.check_rows(states)?;
            Ok(Self::forward_rows(self.simd, mlp, states))
        })?
    }
    /// V(s) of each of `states` (rows of obs_dim).
    pub fn values(&self, states: &[f64]) -> Result<Vec<f64>> {
        self.check_rows(states)?;
        self.value(&vec![0.0; self.obs_dim])?; // refuses learners without V(s)
        self.with_learner(|learner| match learner.critic() {
            Some(critic) => Ok(Self::forward_rows(self.simd, critic, states)),
            None => states
                .chunks(self.obs_dim)
                .map(|s| self.value_of(learner, s))
                .collect(),
        })?
    }
    /// `net` over rows of states, in batches of about a replay's window (a whole trial's 500
    /// rows in one batch measured 2-3x slower per row).
    fn forward_rows(simd: Simd, net: &Mlp, states: &[f64]) -> Vec<f64> {
        let mut f = crate::network::Forward::default();
        let mut out = Vec::with_capacity(states.len() / net.n_in * net.n_out);
        for batch in states.chunks(32 * net.n_in) {
            net.forward(simd, batch, &mut f);
            out.extend_from_slice(&f.y[..batch.len() / net.n_in * net.n_out]);
        }
        out
    }
    /// The one input check, with the learner's precision.
    fn check_values(&self, what: &str, v: &[f64], len: usize) -> Result<()> {
        crate::input::check(what, v, len, self.learner.precision())
    }
    fn check_rows(&self, states: &[f64]) -> Result<()> {
        if !states.len().is_multiple_of(self.obs_dim) {
            return Err(Error::Input(format!(
                "states hold {} values, not rows of obs_dim {}",
                states.len(),
                self.obs_dim
            )));
        }
        self.check_values("states", states, states.len())
    }
    /// Learned parameters (actor and critic).
    pub fn n_parameters(&self) -> usize {
        self.learner.n_parameters()
    }
    /// Transitions in the database (0 for the sequential BAC); in the asynchronous mode, with
    /// every transition observed taken in.
    pub fn database_len(&self) -> usize {
        self.with_learner(|l| l.database_len()).unwrap_or(0)
    }
    /// nu(t): the replays `learn` does by default now; in the asynchronous mode, the updates due
    /// that the learner thread has not done yet.
    pub fn replays_due(&self) -> u64 {
        if self.worker.is_some() {
            return self.backlog();
        }
        self.learner.replays_due(self.steps)
    }

    /// V(state; v) of the critic.
    pub fn value(&self, state: &[f64]) -> Result<f64> {
        self.check_values("state", state, self.obs_dim)?;
        self.with_learner(|learner| self.value_of(learner, state))?
    }

    fn value_of(&self, learner: &dyn Learner, state: &[f64]) -> Result<f64> {
        // Replaying QAC's critic is Q(s, a): it has no value of a state alone.
        learner.value(self.simd, state).ok_or_else(|| {
            Error::Usage(format!(
                "{} has no critic of the state alone",
                self.algorithm()
            ))
        })
    }

    /// Alg. 1/2/3, step 1: the action for `state`. Exploring draws a ~ pi(.; s, theta) and
    /// records it for the `observe` that must follow; otherwise returns mu(s) and records nothing.
    pub fn act(&mut self, state: &[f64], explore: bool) -> Result<Vec<f64>> {
        self.check_not_diverged()?;
        self.check_values("state", state, self.obs_dim)?;
        if self.worker.is_some() {
            return self.act_async(state, explore);
        }
        let mu = self.learner.mean_action(self.simd, state).to_vec();
        if mu.iter().any(|m| !m.is_finite()) {
            // Sound parameters and no mean action: the state is past the networks' arithmetic.
            if self.learner.is_finite(self.simd) {
                return Err(state_too_large(state));
            }
            return Err(self.mark_diverged());
        }
        if !explore {
            return Ok(mu);
        }
        if self.pending.is_some() {
            return Err(act_twice());
        }
        // A state that is not where the last transition led ends that trial there (as a
        // truncation): replayed sums stop at it, and BAC's traces restart.
        if let Some(expected) = self.expected_state.take() {
            if expected != state {
                self.learner.cut_trial();
                self.trials += 1;
            }
        }
        let mut action = vec![0.0; self.act_dim];
        let logp = self
            .learner
            .sample(state, &mu, &mut self.act_rng, &mut action);
        self.pending = Some(Pending {
            state: state.to_vec(),
            action: action.clone(),
            logp,
        });
        Ok(action)
    }

    /// Alg. 1/2, step 2: the outcome of the last exploring action. BAC learns here (Alg. 1 steps
    /// 3-10); the replaying algorithms register the tuple in the database (Alg. 2 steps 2-3).
    /// A transition ends its trial one way: `terminal` and `truncated` are not both true.
    pub fn observe(
        &mut self,
        reward: f64,
        next_state: &[f64],
        terminal: bool,
        truncated: bool,
    ) -> Result<()> {
        self.check_not_diverged()?;
        self.surface()?;
        if self.pending.is_none() {
            return Err(Error::Usage(
                "observe() without a preceding act(state, explore=True): nothing to complete"
                    .into(),
            ));
        }
        self.check_values("reward", &[reward], 1)?;
        self.check_values("next_state", next_state, self.obs_dim)?;
        if terminal && truncated {
            return Err(Error::Input(
                "terminal and truncated are both true, but a transition ends its trial one way: terminal=True if the next state is terminal (its value is 0), else truncated=True if the trial was cut (a time limit)".into(),
            ));
        }
        let p = self.pending.take().expect("checked above");
        let end = if terminal {
            End::Terminal
        } else if truncated {
            End::Truncated
        } else {
            End::Continues
        };
        if self.worker.is_some() {
            self.send(p, reward, next_state, end);
        } else {
            self.learner.observe(
                self.simd,
                &Transition {
                    state: &p.state,
                    action: &p.action,
                    logp: p.logp,
                    reward,
                    next_state,
                    end,
                },
            );
            // A learner that learned here is checked here, as the replaying ones after `learn`.
            if !self.algorithm().replays() {
                self.check_finite()?;
            }
        }
        self.steps += 1;
        if end == End::Continues {
            self.expected_state = Some(next_state.to_vec());
        } else {
            self.trials += 1;
        }
        Ok(())
    }

    /// Alg. 2, step 4: `max_replays` replays (nu(t) if `None`), stopping early at `deadline`.
    /// The sequential BAC has nothing to replay and returns empty statistics. In the
    /// asynchronous mode it replays nothing itself (`max_replays` and `deadline` unused): it
    /// returns the totals of the updates the learner thread did since the last call.
    pub fn learn(
        &mut self,
        max_replays: Option<u64>,
        deadline: Option<Instant>,
    ) -> Result<ReplayStats> {
        self.learn_polling(max_replays, deadline, || Ok(()))
    }

    /// [`learn`](Self::learn) in slices of at most [`POLL_INTERVAL`], calling `poll` between
    /// them (the bindings check for Ctrl-C there, since `learn` runs without the GIL). An error
    /// of `poll` ends learning; the replays done stay done. The replays are the same however
    /// they are sliced: a learner carries nothing from one `learn` call to the next but its
    /// state, so the simulated clock stays bit for bit.
    pub fn learn_polling(
        &mut self,
        max_replays: Option<u64>,
        deadline: Option<Instant>,
        poll: impl FnMut() -> Result<()>,
    ) -> Result<ReplayStats> {
        self.learn_in_slices(max_replays, deadline, Some(POLL_INTERVAL), poll)
    }

    /// `learn_polling` in slices of at most `slice`, or in one call of the learner (`None`).
    pub(crate) fn learn_in_slices(
        &mut self,
        max_replays: Option<u64>,
        deadline: Option<Instant>,
        slice: Option<Duration>,
        mut poll: impl FnMut() -> Result<()>,
    ) -> Result<ReplayStats> {
        self.check_not_diverged()?;
        if self.worker.is_some() {
            return self.learned_async();
        }
        let n = max_replays.unwrap_or_else(|| self.replays_due());
        let mut stats = ReplayStats::default();
        while stats.replays < n {
            let now = Instant::now();
            if deadline.is_some_and(|d| now >= d) {
                break;
            }
            let until = match slice.map(|s| now + s) {
                Some(end) => Some(deadline.map_or(end, |d| d.min(end))),
                None => deadline,
            };
            let (left, before) = (n - stats.replays, stats.replays);
            let learned =
                self.learner
                    .learn(self.simd, left, until, &mut self.replay_rng, &mut stats);
            let returned = Instant::now();
            // A refused update leaves the learner sound: report it, keep the agent usable.
            match learned {
                Err(Error::Diverged(why)) if self.learner.is_finite(self.simd) => {
                    return Err(Error::Diverged(why))
                }
                other => other?,
            }
            // Nothing to check where nothing was replayed (no database, or an empty one).
            if self.learner.database_len() > 0 {
                self.check_finite()?;
            }
            // Fewer replays than asked before the slice's end: the learner has no more to do now.
            if stats.replays - before < left && until.is_none_or(|u| returned < u) {
                break;
            }
            poll()?;
        }
        Ok(stats)
    }

    /// One rule for every learner, after each learning step: the parameters, and the discounted
    /// sum of temporal differences the step took, must be finite; else the agent has diverged.
    fn check_finite(&mut self) -> Result<()> {
        if self.learner.is_finite(self.simd) {
            Ok(())
        } else {
            Err(self.mark_diverged())
        }
    }

    fn mark_diverged(&mut self) -> Error {
        self.diverged = true;
        diverged(self.learner.step_sizes())
    }

    fn check_not_diverged(&self) -> Result<()> {
        if self.diverged {
            return Err(Error::Diverged(format!(
                "this agent's learning diverged (its parameters are no longer finite): it cannot go on or be saved; restart from a checkpoint with lower {} or smaller rewards",
                self.learner.step_sizes()
            )));
        }
        Ok(())
    }

    /// Whether learning diverged (the agent then refuses to act, learn or be saved).
    pub fn diverged(&self) -> bool {
        self.diverged
    }

    /// Everything needed to continue exactly, in `checkpoint`'s format. A diverged
    /// agent is refused: its checkpoint could only restart the divergence. In the asynchronous
    /// mode, the agent at the thread's next update boundary, every transition observed taken
    /// in: the bytes of the inline agent that [`stop_learning`](Self::stop_learning) would
    /// leave then (an error the thread kept is returned instead).
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        self.check_not_diverged()?;
        self.with_seat(|learner, replay_rng| checkpoint::encode(self, learner, replay_rng))?
    }

    /// The agent `to_bytes` wrote, to run with the kernels of `simd`.
    pub fn from_bytes(bytes: &[u8], simd: Simd) -> Result<Self> {
        checkpoint::decode(bytes, simd)
    }

    /// Saves atomically: an interrupted save leaves the previous file at `path` whole. A
    /// diverged agent is refused, and the file at `path` kept.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        crate::atomic::write(path, &self.to_bytes()?)
    }

    pub fn load(path: &std::path::Path, simd: Simd) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| match e.kind() {
            std::io::ErrorKind::OutOfMemory => {
                Error::Memory(format!("out of memory reading {}", path.display()))
            }
            _ => Error::Io(format!("cannot read {}: {e}", path.display())),
        })?;
        Self::from_bytes(&bytes, simd)
    }
}

#[cfg(test)]
mod asynchronous_tests;
#[cfg(test)]
mod tests;
