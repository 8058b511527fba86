//! The SAC learner: Algorithm 1 of Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and
//! Applications" (twin critics, target critics, automatic temperature), with DroQ's dropout and
//! LayerNorm in the critics as an option (Hiraoka et al. 2022), and CrossQ's (Bhatt et al. 2024,
//! "CrossQ: Batch Normalization in Deep Reinforcement Learning for Greater Sample Efficiency and
//! Simplicity", Algorithm 1): batch renormalisation in the actor and the critics, the critics run
//! once on the minibatch's (s, a) and (s', a') together so that their statistics are those of
//! both, the targets from that same pass, and no target critics. `\[ours\]` marks what felis
//! decided.
//!
//! Networks are f32 (the API is f64). Four random streams of one seed: initialisation,
//! exploration (the actions' noise, which so does not depend on how many updates ran), the
//! updates' draws (minibatch indices and the reparameterisation noise), and dropout masks.
use super::adam::Adam;
use super::batch_norm::{Mode, Stats};
use super::buffer::{Minibatch, ReplayBuffer};
use super::dense::{Mlp, Tape};
use super::f32_codec;
use super::settings::SacSettings;
use super::squashed;
use crate::codec::{corrupt, Reader, Writer};
use crate::error::{Error, Result};
use crate::input;
use crate::memory;
use crate::rng::Rng;

mod acting;
mod checkpoint;
mod crossq;
mod update;

const STREAM_INIT: u64 = 0x5AC0;
const STREAM_EXPLORE: u64 = 0x5AC1;
const STREAM_UPDATE: u64 = 0x5AC2;
const STREAM_DROPOUT: u64 = 0x5AC3;

/// What one [`Sac::update`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateStats {
    /// `J_Q = 0.5 (mean (Q1 - y)^2 + mean (Q2 - y)^2)` (SB3's critic loss) before the step.
    pub critic_loss: f64,
    /// The minibatch's mean of `(Q1 + Q2) / 2`.
    pub mean_q: f64,
    /// The temperature after the update.
    pub alpha: f64,
    /// `J_pi = mean(alpha log pi - min Q)`, when the actor updated.
    pub actor_loss: Option<f64>,
    /// The policy's entropy estimate `-mean log pi` on the minibatch, when the actor updated.
    pub entropy: Option<f64>,
}

/// The parts of an [`Sac::update`], in their order, as [`Sac::update_marked`] marks their ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// The minibatch drawn from the replay buffer.
    Sample,
    /// The soft targets y: the policy on the next states, the target critics (CrossQ: the
    /// policy alone; its critics give the targets in their forward pass).
    Target,
    /// Both critics on the minibatch, and their losses' output gradients.
    CriticForward,
    /// The critics' parameter gradients.
    CriticBackward,
    /// Adam on both critics.
    CriticAdam,
    /// The policy on the states and both critics on its actions (when the actor updates).
    ActorForward,
    /// dQ/da through the critics, the squashed Gaussian and the policy's gradient.
    ActorBackward,
    /// Adam on the policy and the temperature's step.
    ActorAdam,
    /// The target critics' Polyak average (none in CrossQ) and the finiteness check.
    Polyak,
}

impl Phase {
    pub const ALL: [Phase; 9] = [
        Phase::Sample,
        Phase::Target,
        Phase::CriticForward,
        Phase::CriticBackward,
        Phase::CriticAdam,
        Phase::ActorForward,
        Phase::ActorBackward,
        Phase::ActorAdam,
        Phase::Polyak,
    ];
}

/// Buffers reused by every update (not state: never saved).
#[derive(Clone, Debug, Default)]
struct Work {
    mb: Minibatch,
    /// Soft Bellman targets y.
    y: Vec<f32>,
    /// Critic inputs `[s | a]`.
    sa: Vec<f32>,
    eps: Vec<f32>,
    a_pi: Vec<f32>,
    log_pi: Vec<f32>,
    q: [Vec<f32>; 2],
    dq: [Vec<f32>; 2],
    dq_da: [Vec<f32>; 2],
    d_a: Vec<f32>,
    d_log_pi: Vec<f32>,
    d_out: Vec<f32>,
    q_grad: [Vec<f32>; 2],
    pi_grad: Vec<f32>,
    pi_tape: Tape,
    q_tape: [Tape; 2],
}

impl Work {
    /// `a ~ pi(.|s)` reparameterised, with its `log pi`, for the minibatch's states (`next`: its
    /// next states) into `a_pi` and `log_pi`, the noise `eps` drawn from `rng`; then the critics'
    /// input `[s | a]` into `sa`. `bn`: how a batch-normalised actor normalises.
    fn sample_policy(
        &mut self,
        (actor, phi, bn): (&Mlp, &[f32], Option<Mode>),
        rng: &mut Rng,
        next: bool,
        ad: usize,
    ) {
        let (b, od) = (self.mb.len, actor.n_in());
        let s = if next {
            &self.mb.next_obs
        } else {
            &self.mb.obs
        };
        let out = actor.forward_with(phi, s, b, None, bn, &mut self.pi_tape);
        normals(rng, b * ad, &mut self.eps);
        self.a_pi.resize(b * ad, 0.0);
        self.log_pi.resize(b, 0.0);
        squashed::sample(out, &self.eps, ad, &mut self.a_pi, &mut self.log_pi);
        concat_rows(s, od, &self.a_pi, ad, &mut self.sa);
    }

    /// Both critics (parameters `thetas`) on `sa` into `q`, dropout on as in training; batch
    /// normalisation (`stats`, where the critics have it) by the running statistics.
    fn critic_values(
        &mut self,
        critic: &Mlp,
        thetas: &[Vec<f32>; 2],
        stats: &[Stats; 2],
        rng: &mut Rng,
    ) {
        let b = self.mb.len;
        for (((theta, tape), q_out), st) in thetas
            .iter()
            .zip(&mut self.q_tape)
            .zip(&mut self.q)
            .zip(stats)
        {
            let bn = Some(Mode::Eval(st));
            let q = critic.forward_with(theta, &self.sa, b, Some(&mut *rng), bn, tape);
            q_out.clear();
            q_out.extend_from_slice(q);
        }
    }
}

/// A SAC learner: act, observe, update; all of its state encodes and decodes bit for bit.
#[derive(Clone, Debug)]
pub struct Sac {
    obs_dim: usize,
    act_dim: usize,
    settings: SacSettings,
    target_entropy: f32,
    actor: Mlp,
    critic: Mlp,
    /// The policy's parameters phi.
    phi: Vec<f32>,
    /// The twin critics theta_1, theta_2 and their targets theta_bar_1, theta_bar_2 (empty in
    /// CrossQ, which has none).
    theta: [Vec<f32>; 2],
    theta_bar: [Vec<f32>; 2],
    /// CrossQ: the running statistics of the actor's and the critics' batch normalisation
    /// (empty without it).
    phi_stats: Stats,
    theta_stats: [Stats; 2],
    log_alpha: f32,
    adam_phi: Adam,
    adam_theta: [Adam; 2],
    adam_alpha: Adam,
    buffer: ReplayBuffer,
    /// Transitions observed and critic updates done.
    steps: u64,
    updates: u64,
    explore_rng: Rng,
    update_rng: Rng,
    dropout_rng: Rng,
    work: Work,
}

/// `y = r + gamma (1 - d) (min(Q_bar_1, Q_bar_2) - alpha log pi(a'|s'))` (Haarnoja et al. 2018,
/// the soft value of the next state with the smaller of the two target critics, as in their
/// practical algorithm): a terminal state bootstraps 0.
pub(crate) fn soft_target(
    r: f32,
    terminal: f32,
    gamma: f32,
    q1: f32,
    q2: f32,
    alpha: f32,
    log_pi: f32,
) -> f32 {
    r + gamma * (1.0 - terminal) * (q1.min(q2) - alpha * log_pi)
}

/// `theta_bar <- tau theta + (1 - tau) theta_bar` (Alg. 1, the target update).
pub(crate) fn polyak(theta_bar: &mut [f32], theta: &[f32], tau: f32) {
    for (t, s) in theta_bar.iter_mut().zip(theta) {
        *t = tau * s + (1.0 - tau) * *t;
    }
}

/// Row-wise `[x | y]` of two batch-major matrices.
fn concat_rows(x: &[f32], nx: usize, y: &[f32], ny: usize, out: &mut Vec<f32>) {
    out.clear();
    append_rows(x, nx, y, ny, out);
}

/// The rows `[x_k, y_k]` appended to `out` (CrossQ's joint batch: its second half).
fn append_rows(x: &[f32], nx: usize, y: &[f32], ny: usize, out: &mut Vec<f32>) {
    for (a, b) in x.chunks_exact(nx).zip(y.chunks_exact(ny)) {
        out.extend_from_slice(a);
        out.extend_from_slice(b);
    }
}

/// One critic's share of `J_Q = 0.5 mean (Q_i - y)^2` over the rows of `y`, added to `loss`, and
/// of the mean Q to `sum_q`; `dJ_Q/dQ_i = (Q_i - y) / B` into `dq`.
fn squared_error(q: &[f32], y: &[f32], dq: &mut Vec<f32>, loss: &mut f64, sum_q: &mut f64) {
    let b = y.len();
    dq.clear();
    for (qk, yk) in q.iter().zip(y) {
        let e = qk - yk;
        *loss += 0.5 * (e as f64) * (e as f64) / b as f64;
        *sum_q += *qk as f64 / 2.0;
        dq.push(e / b as f32);
    }
}

fn normals(rng: &mut Rng, n: usize, out: &mut Vec<f32>) {
    out.clear();
    out.extend((0..n).map(|_| rng.normal() as f32));
}

fn check_input(what: &str, v: &[f64], len: usize) -> Result<()> {
    input::check(what, v, len, input::F32)
}

/// Whether Adam may step along `grad`: finite, and small enough that its square, Adam's second
/// moment, stays finite in f32 (past that the step would be 0 for good).
fn steppable(grad: &[f32]) -> bool {
    let limit = input::F32.limit as f32;
    grad.iter().all(|g| g.abs() <= limit) // false for NaN too
}

/// The most state or action dimensions of a SAC learner: far more than a robot has, few enough
/// that no size of its networks overflows.
pub const MAX_DIM: usize = 1 << 20;

/// Refuses sizes the machine cannot hold before anything is allocated, so that they are an
/// error (a `MemoryError` in Python) and not an abort: the parameters with their targets and
/// Adam moments, the full replay buffer and a minibatch's activations, all in f32.
fn check_room(
    s: &SacSettings,
    obs_dim: usize,
    act_dim: usize,
    actor_params: usize,
    critic_params: usize,
) -> Result<()> {
    let widest = s
        .actor_hidden
        .iter()
        .chain(&s.critic_hidden)
        .max()
        .copied()
        .unwrap_or(0);
    let layers = s.actor_hidden.len().max(s.critic_hidden.len()) + 1;
    // phi and its two moments; each twin, its target and its two moments.
    let parameters = 3.0 * actor_params as f64 + 8.0 * critic_params as f64;
    let buffer = s.buffer_size as f64 * (2 * obs_dim + act_dim + 2) as f64;
    // Forward tapes and gradients of the actor and both critics, a few rows of each layer.
    let batch = s.batch_size as f64 * ((widest + obs_dim + act_dim) * layers * 12) as f64;
    let bytes = 4.0 * (parameters + buffer + batch);
    if bytes > 64e9 {
        return Err(Error::Setting(format!(
            "a SAC learner of these sizes needs {:.0} GB (networks {actor_params} + 2 x {critic_params} parameters, a buffer of {} transitions, batches of {}); use smaller hidden widths, database_size or batch_size",
            bytes / 1e9,
            s.buffer_size,
            s.batch_size
        )));
    }
    // Address space for all of it, asked for once and given back.
    let mut probe: Vec<u8> = Vec::new();
    memory::reserve(
        &mut probe,
        bytes as usize,
        "the SAC learner's networks, buffer and batches",
    )
}

impl Sac {
    /// A learner for `obs_dim`-dimensional states and `act_dim`-dimensional actions.
    pub fn new(obs_dim: usize, act_dim: usize, settings: SacSettings, seed: u64) -> Result<Self> {
        let (actor, critic) = Self::networks(obs_dim, act_dim, &settings)?;
        let bn = settings.batch_norm;
        check_room(
            &settings,
            obs_dim,
            act_dim,
            actor.n_params(),
            critic.n_params(),
        )?;
        // Initialise phi, theta_1, theta_2; the targets start as copies (Alg. 1, line 1).
        let mut init = Rng::new(seed, STREAM_INIT);
        let phi = actor.init(&mut init);
        let theta = [critic.init(&mut init), critic.init(&mut init)];
        let target_entropy = settings.target_entropy.unwrap_or(-(act_dim as f64)) as f32;
        let adam = |n: usize| Adam::new(n).with_beta1(settings.adam_beta1);
        Ok(Sac {
            obs_dim,
            act_dim,
            target_entropy,
            adam_phi: adam(actor.n_params()),
            adam_theta: [adam(critic.n_params()), adam(critic.n_params())],
            adam_alpha: adam(1),
            log_alpha: settings.initial_alpha.ln() as f32,
            buffer: ReplayBuffer::new(obs_dim, act_dim, settings.buffer_size),
            theta_bar: if bn {
                [Vec::new(), Vec::new()]
            } else {
                theta.clone()
            },
            theta,
            phi_stats: actor.new_stats(),
            theta_stats: [critic.new_stats(), critic.new_stats()],
            phi,
            actor,
            critic,
            settings,
            steps: 0,
            updates: 0,
            explore_rng: Rng::new(seed, STREAM_EXPLORE),
            update_rng: Rng::new(seed, STREAM_UPDATE),
            dropout_rng: Rng::new(seed, STREAM_DROPOUT),
            work: Work::default(),
        })
    }

    /// The actor's and the critics' shapes (nothing allocated), for settings and sizes that
    /// are valid.
    fn networks(obs_dim: usize, act_dim: usize, settings: &SacSettings) -> Result<(Mlp, Mlp)> {
        settings.validate()?;
        let dims = 1..=MAX_DIM;
        if !(dims.contains(&obs_dim) && dims.contains(&act_dim)) {
            return Err(Error::Setting(format!(
                "a SAC learner needs 1 to {MAX_DIM} state and action dimensions (got {obs_dim} and {act_dim})"
            )));
        }
        let sizes = |n_in: usize, hidden: &[usize], n_out: usize| {
            let mut s = vec![n_in];
            s.extend_from_slice(hidden);
            s.push(n_out);
            s
        };
        let bn = settings.batch_norm;
        let actor = Mlp::build(
            &sizes(obs_dim, &settings.actor_hidden, 2 * act_dim),
            false,
            0.0,
            bn,
        );
        let critic = Mlp::build(
            &sizes(obs_dim + act_dim, &settings.critic_hidden, 1),
            settings.layer_norm,
            settings.dropout as f32,
            bn,
        );
        Ok((actor, critic))
    }

    /// The parameters of the policy and the twin critics of a learner of these sizes, without
    /// building it (an error for sizes [`new`](Self::new) refuses).
    pub fn parameters_for(obs_dim: usize, act_dim: usize, settings: &SacSettings) -> Result<usize> {
        let (actor, critic) = Self::networks(obs_dim, act_dim, settings)?;
        Ok(actor.n_params() + 2 * critic.n_params())
    }

    pub fn settings(&self) -> &SacSettings {
        &self.settings
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// Transitions observed so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// Critic updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }
    /// The temperature alpha.
    pub fn alpha(&self) -> f64 {
        (self.log_alpha as f64).exp()
    }

    /// The action for `state`, in the caller's units (`tanh(.) * action_bound`). Exploring: uniform
    /// random actions for the first `learning_starts` steps (as SB3), then `tanh(mu + sigma eps)`;
    /// not exploring: the deterministic `tanh(mu)`.
    pub fn act(&mut self, state: &[f64], explore: bool) -> Result<Vec<f64>> {
        check_input("state", state, self.obs_dim)?;
        let bound = self.settings.action_bound;
        if explore && self.steps < self.settings.learning_starts {
            return Ok(acting::uniform_action(
                &mut self.explore_rng,
                self.act_dim,
                bound,
            ));
        }
        let w = &mut self.work;
        let rng = explore.then_some(&mut self.explore_rng);
        let policy = (&self.actor, &self.phi[..], &self.phi_stats);
        let a = acting::policy_action(policy, self.act_dim, state, rng, &mut w.pi_tape, &mut w.eps);
        if a.iter().any(|x| !x.is_finite()) {
            if self.is_finite() {
                return Err(Error::Input(
                    "the SAC actor's output is not finite for this state although its parameters are: the state is too large for its f32 arithmetic; scale the states down".into(),
                ));
            }
            return Err(Error::Diverged(format!(
                "the SAC actor's output is not finite for this state (after {} updates): its parameters are not finite; resume from an earlier checkpoint",
                self.updates
            )));
        }
        Ok(a.iter().map(|&x| x as f64 * bound).collect())
    }

    /// Stores the transition (state, action, reward, next_state) in the replay buffer D.
    /// `terminal`: the episode ended in a state of no future reward (the target bootstraps 0);
    /// `truncated`: it was cut off (a time limit), which bootstraps from `next_state` like other
    /// step, so only `terminal` is stored. Actions are in the caller's units, within the bound.
    pub fn observe(
        &mut self,
        state: &[f64],
        action: &[f64],
        reward: f64,
        next_state: &[f64],
        terminal: bool,
        truncated: bool,
    ) -> Result<()> {
        let _ = truncated; // see the doc: a truncation is a non-terminal step for the target
        check_input("state", state, self.obs_dim)?;
        check_input("action", action, self.act_dim)?;
        check_input("next_state", next_state, self.obs_dim)?;
        check_input("reward", &[reward], 1)?;
        let bound = self.settings.action_bound;
        // [ours] A little slack for actions that went through another float type on the way.
        if let Some(i) = action.iter().position(|a| a.abs() > bound * (1.0 + 1e-6)) {
            return Err(Error::Input(format!(
                "action[{i}] = {} is outside [-{bound}, {bound}] (the learner's action_bound): pass the action act returned, or raise action_bound",
                action[i]
            )));
        }
        let a: Vec<f32> = action
            .iter()
            .map(|&x| (x / bound).clamp(-1.0, 1.0) as f32)
            .collect();
        self.buffer.push(state, &a, reward, next_state, terminal);
        self.steps += 1;
        Ok(())
    }

    /// Whether [`update`](Self::update) may run: `learning_starts` transitions (and at least one)
    /// have been observed.
    pub fn can_update(&self) -> bool {
        self.steps >= self.settings.learning_starts.max(1)
    }
}

/// What the agent's adapter ([`super::adapter`]) reads of a learner.
impl Sac {
    /// Learned parameters: the policy's and the twin critics' (not their targets).
    pub fn n_parameters(&self) -> usize {
        self.phi.len() + self.theta[0].len() + self.theta[1].len()
    }
    /// Whether every learned parameter and the temperature are finite.
    pub fn is_finite(&self) -> bool {
        self.log_alpha.is_finite()
            && [&self.phi, &self.theta[0], &self.theta[1]]
                .iter()
                .all(|p| p.iter().all(|x| x.is_finite()))
    }
    /// Transitions in the replay buffer.
    pub fn buffer_len(&self) -> usize {
        self.buffer.len()
    }
}

#[cfg(test)]
mod tests;
