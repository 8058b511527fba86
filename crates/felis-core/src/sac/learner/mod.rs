//! The SAC learner: Algorithm 1 of Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and
//! Applications" (twin critics, target critics, automatic temperature), with DroQ's dropout and
//! LayerNorm in the critics as an option (Hiraoka et al. 2022), and CrossQ's (Bhatt et al. 2024,
//! "CrossQ: Batch Normalization in Deep Reinforcement Learning for Greater Sample Efficiency and
//! Simplicity", Algorithm 1): batch renormalisation in the actor and the critics, the critics run
//! once on the minibatch's (s, a) and (s', a') together so that their statistics are those of
//! both, the targets from that same pass, and no target critics. `[ours]` marks what felis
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
pub fn soft_target(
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
pub fn polyak(theta_bar: &mut [f32], theta: &[f32], tau: f32) {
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
            let rng = &mut self.explore_rng;
            return Ok((0..self.act_dim)
                .map(|_| (2.0 * rng.uniform() - 1.0) * bound)
                .collect());
        }
        let s: Vec<f32> = state.iter().map(|&x| x as f32).collect();
        let w = &mut self.work;
        let bn = Some(Mode::Eval(&self.phi_stats));
        let out = self
            .actor
            .forward_with(&self.phi, &s, 1, None, bn, &mut w.pi_tape);
        let mut a = vec![0.0f32; self.act_dim];
        if explore {
            normals(&mut self.explore_rng, self.act_dim, &mut w.eps);
            squashed::sample(out, &w.eps, self.act_dim, &mut a, &mut [0.0]);
        } else {
            squashed::mean_action(out, self.act_dim, &mut a);
        }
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

    /// One gradient update (Alg. 1's gradient step): the twin critics on a minibatch, then every
    /// `actor_every` critic updates the policy and the temperature, then the target critics.
    pub fn update(&mut self) -> Result<UpdateStats> {
        self.update_marked(|_| {})
    }

    /// [`update`](Self::update), calling `mark(phase)` as each [`Phase`] ends: a profiler's hook
    /// (`update` passes a closure that does nothing, which compiles away).
    pub fn update_marked(&mut self, mut mark: impl FnMut(Phase)) -> Result<UpdateStats> {
        if !self.can_update() {
            return Err(Error::Usage(format!(
                "SAC update before learning_starts = {} transitions were observed ({} so far): observe more first, or check can_update()",
                self.settings.learning_starts, self.steps
            )));
        }
        let alpha = self.log_alpha.exp();
        // Alg. 1: sample a minibatch from D ([ours]: uniformly, with replacement, as SB3).
        let batch = self.settings.batch_size;
        self.buffer
            .sample(&mut self.update_rng, batch, &mut self.work.mb);
        mark(Phase::Sample);
        // Alg. 1: theta_i <- theta_i - lambda_Q grad J_Q(theta_i), i in {1, 2}.
        // The critics' running statistics move in their training pass: kept to undo it, should
        // the step be refused (a few hundred values; empty without batch normalisation).
        let theta_stats = self.theta_stats.clone();
        let (critic_loss, mean_q) = if self.settings.batch_norm {
            // CrossQ Alg. 1: a' ~ pi(.|s'), then Q_i on [(s, a); (s', a')] in one pass.
            self.next_actions();
            mark(Phase::Target);
            self.joint_critic_forward(alpha)
        } else {
            self.soft_targets(alpha);
            mark(Phase::Target);
            self.critic_forward()
        };
        mark(Phase::CriticForward);
        self.critic_backward();
        mark(Phase::CriticBackward);
        // [ours] A step along a gradient that is not finite would end the learner: not taken.
        if !critic_loss.is_finite() || !self.work.q_grad.iter().all(|g| steppable(g)) {
            self.theta_stats = theta_stats;
            return Err(self.refused("the critics' loss or gradient"));
        }
        for i in 0..2 {
            self.adam_theta[i].step(
                &mut self.theta[i],
                &self.work.q_grad[i],
                self.settings.critic_lr,
            );
        }
        mark(Phase::CriticAdam);
        let (mut actor_loss, mut entropy) = (None, None);
        if (self.updates + 1).is_multiple_of(self.settings.actor_every as u64) {
            // Alg. 1: phi <- phi - lambda_pi grad J_pi(phi).
            let phi_stats = self.phi_stats.clone();
            let (loss, mean_log_pi) = self.actor_forward(alpha);
            mark(Phase::ActorForward);
            self.actor_backward(alpha);
            mark(Phase::ActorBackward);
            // Alg. 1: alpha <- alpha - lambda grad J(alpha), J(alpha) = E[-alpha (log pi + H_bar)]
            // (Sec. 5, automating entropy adjustment); [ours, as SB3] on log alpha, so alpha > 0.
            let grad = -(mean_log_pi + self.target_entropy);
            if !loss.is_finite() || !steppable(&self.work.pi_grad) || !steppable(&[grad]) {
                self.phi_stats = phi_stats;
                return Err(
                    self.refused("the actor's loss or gradient (the critics' step was taken)")
                );
            }
            self.adam_phi
                .step(&mut self.phi, &self.work.pi_grad, self.settings.actor_lr);
            let log_alpha = std::slice::from_mut(&mut self.log_alpha);
            self.adam_alpha
                .step(log_alpha, &[grad], self.settings.alpha_lr);
            mark(Phase::ActorAdam);
            actor_loss = Some(loss as f64);
            entropy = Some(-mean_log_pi as f64);
        }
        // Alg. 1: theta_bar_i <- tau theta_i + (1 - tau) theta_bar_i (CrossQ has no targets).
        if !self.settings.batch_norm {
            for i in 0..2 {
                polyak(
                    &mut self.theta_bar[i],
                    &self.theta[i],
                    self.settings.tau as f32,
                );
            }
        }
        self.updates += 1;
        self.check_finite(critic_loss, actor_loss)?;
        mark(Phase::Polyak);
        Ok(UpdateStats {
            critic_loss,
            mean_q,
            alpha: self.alpha(),
            actor_loss,
            entropy,
        })
    }

    /// The soft Bellman targets y of the minibatch into `work.y`, with a' ~ pi(.|s') drawn afresh.
    fn soft_targets(&mut self, alpha: f32) {
        let w = &mut self.work;
        let actor = (&self.actor, &self.phi[..], None);
        w.sample_policy(actor, &mut self.update_rng, true, self.act_dim);
        // DroQ: the target critics keep dropout on, as the critics.
        let (theta_bar, stats) = (&self.theta_bar, &self.theta_stats);
        w.critic_values(&self.critic, theta_bar, stats, &mut self.dropout_rng);
        let b = w.mb.len;
        let gamma = self.settings.gamma as f32;
        w.y.clear();
        for k in 0..b {
            let (r, d) = (w.mb.reward[k], w.mb.terminal[k]);
            w.y.push(soft_target(
                r,
                d,
                gamma,
                w.q[0][k],
                w.q[1][k],
                alpha,
                w.log_pi[k],
            ));
        }
    }

    /// CrossQ: a' ~ pi(.|s') for the minibatch's next states, the actor normalised by its running
    /// statistics (SBX's evaluation mode), into `work.a_pi` and `work.log_pi`.
    fn next_actions(&mut self) {
        let actor = (
            &self.actor,
            &self.phi[..],
            Some(Mode::Eval(&self.phi_stats)),
        );
        let w = &mut self.work;
        w.sample_policy(actor, &mut self.update_rng, true, self.act_dim);
    }

    /// CrossQ: both critics on the joint batch `[(s, a); (s', a')]` (2B rows) in training mode,
    /// so that batch normalisation's statistics are those of both halves; from the second half
    /// the targets `y = r + gamma (1 - d) (min_i Q_i(s', a') - alpha log pi(a'|s'))`, held fixed;
    /// and `dJ_Q/dQ_i` into `work.dq` (`(Q_i - y) / B` on the first half, 0 on the second).
    /// Returns `J_Q` and the mean Q on the first half.
    fn joint_critic_forward(&mut self, alpha: f32) -> (f64, f64) {
        let (od, ad, w) = (self.obs_dim, self.act_dim, &mut self.work);
        let b = w.mb.len;
        concat_rows(&w.mb.obs, od, &w.mb.act, ad, &mut w.sa);
        append_rows(&w.mb.next_obs, od, &w.a_pi, ad, &mut w.sa);
        for i in 0..2 {
            let bn = Some(Mode::training(&mut self.theta_stats[i]));
            let rng = Some(&mut self.dropout_rng);
            let theta = &self.theta[i];
            let q = self
                .critic
                .forward_with(theta, &w.sa, 2 * b, rng, bn, &mut w.q_tape[i]);
            w.q[i].clear();
            w.q[i].extend_from_slice(q);
        }
        let gamma = self.settings.gamma as f32;
        w.y.clear();
        for k in 0..b {
            let (q1, q2) = (w.q[0][b + k], w.q[1][b + k]);
            let (r, d) = (w.mb.reward[k], w.mb.terminal[k]);
            w.y.push(soft_target(r, d, gamma, q1, q2, alpha, w.log_pi[k]));
        }
        let (mut loss, mut sum_q) = (0.0f64, 0.0f64);
        for i in 0..2 {
            squared_error(&w.q[i][..b], &w.y, &mut w.dq[i], &mut loss, &mut sum_q);
            w.dq[i].resize(2 * b, 0.0);
        }
        (loss, sum_q / b as f64)
    }

    /// `J_Q` and its gradient for each critic into `work.q_grad` (the targets y held fixed);
    /// returns `J_Q` and the mean Q. (The tests' entry; `update` marks the two halves apart.)
    #[cfg(test)]
    fn critic_gradients(&mut self) -> (f64, f64) {
        let loss_and_mean_q = self.critic_forward();
        self.critic_backward();
        loss_and_mean_q
    }

    /// Both critics on the minibatch, and `dJ_Q/dQ_i` into `work.dq`; returns `J_Q` and the mean Q.
    fn critic_forward(&mut self) -> (f64, f64) {
        let (od, ad, w) = (self.obs_dim, self.act_dim, &mut self.work);
        let b = w.mb.len;
        concat_rows(&w.mb.obs, od, &w.mb.act, ad, &mut w.sa);
        let (mut loss, mut sum_q) = (0.0f64, 0.0f64);
        for i in 0..2 {
            let rng = Some(&mut self.dropout_rng);
            let q = self
                .critic
                .forward(&self.theta[i], &w.sa, b, rng, &mut w.q_tape[i]);
            squared_error(q, &w.y, &mut w.dq[i], &mut loss, &mut sum_q);
        }
        (loss, sum_q / b as f64)
    }

    /// The critics' gradients into `work.q_grad`, after [`critic_forward`](Self::critic_forward).
    fn critic_backward(&mut self) {
        let w = &mut self.work;
        for i in 0..2 {
            w.q_grad[i].resize(self.critic.n_params(), 0.0);
            let grad = Some(&mut w.q_grad[i][..]);
            self.critic
                .backward(&self.theta[i], &mut w.q_tape[i], &w.dq[i], grad, None);
        }
    }

    /// `J_pi(phi) = mean(alpha log pi(a|s) - min_i Q_i(s, a))`, `a = tanh(mu + sigma eps)` (the
    /// policy objective reparameterised, with the twin minimum), and its gradient into
    /// `work.pi_grad`, through the critics' dQ/da; returns `J_pi` and the mean log pi. (The tests'
    /// entry; `update` marks the two halves apart.)
    #[cfg(test)]
    fn actor_gradients(&mut self, alpha: f32) -> (f32, f32) {
        let loss_and_mean_log_pi = self.actor_forward(alpha);
        self.actor_backward(alpha);
        loss_and_mean_log_pi
    }

    /// `a ~ pi(.|s)`, both critics on it and `dJ_pi/dQ_i` into `work.dq`; returns `J_pi` and the
    /// mean log pi.
    fn actor_forward(&mut self, alpha: f32) -> (f32, f32) {
        let (ad, w) = (self.act_dim, &mut self.work);
        let b = w.mb.len;
        // CrossQ: the actor in training mode (its statistics move), the critics in evaluation.
        let bn = Some(Mode::training(&mut self.phi_stats));
        let actor = (&self.actor, &self.phi[..], bn);
        w.sample_policy(actor, &mut self.update_rng, false, ad);
        let (theta, stats) = (&self.theta, &self.theta_stats);
        w.critic_values(&self.critic, theta, stats, &mut self.dropout_rng);
        // dJ/dQ_i = -1/B on the row's smaller critic, 0 on the other.
        let (mut loss, mut sum_log_pi) = (0.0f32, 0.0f32);
        for i in 0..2 {
            w.dq[i].clear();
        }
        for k in 0..b {
            let first = w.q[0][k] <= w.q[1][k];
            let q_min = w.q[0][k].min(w.q[1][k]);
            loss += (alpha * w.log_pi[k] - q_min) / b as f32;
            sum_log_pi += w.log_pi[k];
            w.dq[0].push(if first { -1.0 / b as f32 } else { 0.0 });
            w.dq[1].push(if first { 0.0 } else { -1.0 / b as f32 });
        }
        (loss, sum_log_pi / b as f32)
    }

    /// `grad J_pi(phi)` into `work.pi_grad` through the critics' dQ/da, after
    /// [`actor_forward`](Self::actor_forward).
    fn actor_backward(&mut self, alpha: f32) {
        let (od, ad, w) = (self.obs_dim, self.act_dim, &mut self.work);
        let b = w.mb.len;
        // dQ_i/da: the critics' input gradients in the action's columns only.
        for i in 0..2 {
            w.dq_da[i].resize(b * ad, 0.0);
            let dx = Some(&mut w.dq_da[i][..]);
            let (theta, tape) = (&self.theta[i], &mut w.q_tape[i]);
            self.critic
                .backward_to_inputs_from(theta, tape, &w.dq[i], None, od, dx);
        }
        w.d_a.clear();
        w.d_a
            .extend(w.dq_da[0].iter().zip(&w.dq_da[1]).map(|(x, y)| x + y));
        w.d_log_pi.clear();
        w.d_log_pi.resize(b, alpha / b as f32);
        w.d_out.resize(b * 2 * ad, 0.0);
        let out = &w.pi_tape.out;
        squashed::backward(out, &w.eps, &w.a_pi, ad, &w.d_a, &w.d_log_pi, &mut w.d_out);
        w.pi_grad.resize(self.actor.n_params(), 0.0);
        let grad = Some(&mut w.pi_grad[..]);
        self.actor
            .backward(&self.phi, &mut w.pi_tape, &w.d_out, grad, None);
    }

    /// The error of a step not taken: the parameters stay finite, the learner usable.
    fn refused(&self, what: &str) -> Error {
        Error::Diverged(format!(
            "SAC's update {}: {what} is not finite or past f32's range (|x| > {:e}), so that step was not taken and the agent can still act, learn and be saved; lower critic_lr / actor_lr or updates_per_step, or scale the states and rewards down",
            self.updates + 1,
            input::F32.limit
        ))
    }

    fn check_finite(&self, critic_loss: f64, actor_loss: Option<f64>) -> Result<()> {
        let params = [
            ("actor", &self.phi),
            ("critic 1", &self.theta[0]),
            ("critic 2", &self.theta[1]),
        ];
        let bad_param = params
            .iter()
            .find(|(_, p)| p.iter().any(|x| !x.is_finite()));
        let what = if !critic_loss.is_finite() || actor_loss.is_some_and(|l| !l.is_finite()) {
            Some("a loss")
        } else if !self.log_alpha.is_finite() {
            Some("the temperature")
        } else {
            bad_param.map(|(name, _)| *name)
        };
        match what {
            None => Ok(()),
            Some(what) => Err(Error::Diverged(format!(
                "SAC diverged after {} updates: {what} is not finite; lower the learning rates or the update ratio, and resume from an earlier checkpoint",
                self.updates
            ))),
        }
    }

    /// All state: shapes and settings, parameters, targets, Adam moments, the buffer, counters and
    /// the generators, so that [`decode`](Self::decode) continues bit for bit.
    pub fn encode(&self, w: &mut Writer) {
        w.str("sac");
        w.u64(self.obs_dim as u64);
        w.u64(self.act_dim as u64);
        self.settings.encode(w);
        for p in [
            &self.phi,
            &self.theta[0],
            &self.theta[1],
            &self.theta_bar[0],
            &self.theta_bar[1],
        ] {
            f32_codec::write(w, p);
        }
        for stats in [&self.phi_stats, &self.theta_stats[0], &self.theta_stats[1]] {
            f32_codec::write(w, &stats.mean);
            f32_codec::write(w, &stats.var);
            w.u64(stats.passes);
        }
        f32_codec::write(w, &[self.log_alpha]);
        for adam in [
            &self.adam_phi,
            &self.adam_theta[0],
            &self.adam_theta[1],
            &self.adam_alpha,
        ] {
            adam.encode(w);
        }
        self.buffer.encode(w);
        w.u64(self.steps);
        w.u64(self.updates);
        for rng in [&self.explore_rng, &self.update_rng, &self.dropout_rng] {
            for x in rng.state() {
                w.u64(x);
            }
        }
    }

    /// A learner as [`encode`](Self::encode) wrote it.
    pub fn decode(r: &mut Reader) -> Result<Self> {
        let (obs_dim, act_dim, settings) = Self::decode_header(r)?;
        // Sizes the memory cannot hold stay a memory error: the record may be sound.
        let mut s = Sac::new(obs_dim, act_dim, settings, 0).map_err(|e| match e {
            Error::Memory(_) => e,
            other => corrupt(&other.to_string()),
        })?;
        s.decode_state(r)?;
        Ok(s)
    }

    /// The shapes and settings that open the record: what a learner to read the rest into is
    /// built from.
    pub fn decode_header(r: &mut Reader) -> Result<(usize, usize, SacSettings)> {
        if r.str()? != "sac" {
            return Err(corrupt("not a SAC learner's record"));
        }
        let obs_dim = r.size(MAX_DIM, "the SAC learner's state dimension")?;
        let act_dim = r.size(MAX_DIM, "the SAC learner's action dimension")?;
        Ok((obs_dim, act_dim, SacSettings::decode(r)?))
    }

    /// The rest of the record into this learner, built from its header: every array must have
    /// the length this learner's shapes give it.
    pub fn decode_state(&mut self, r: &mut Reader) -> Result<()> {
        let s = self;
        let (na, nc) = (s.actor.n_params(), s.critic.n_params());
        s.phi = f32_codec::read(r, na, "the actor")?;
        for (i, what) in ["critic 1", "critic 2"].iter().enumerate() {
            s.theta[i] = f32_codec::read(r, nc, what)?;
        }
        let n_bar = s.theta_bar[0].len();
        for (i, what) in ["target critic 1", "target critic 2"].iter().enumerate() {
            s.theta_bar[i] = f32_codec::read(r, n_bar, what)?;
        }
        // Format 4 added the running statistics (empty without batch normalisation).
        if r.version() >= 4 {
            let sizes = [s.phi_stats.mean.len(), s.theta_stats[0].mean.len()];
            let whats = ["the actor", "critic 1", "critic 2"];
            for (k, what) in whats.iter().enumerate() {
                let n = sizes[k.min(1)];
                let mean = f32_codec::read(r, n, &format!("{what}'s running means"))?;
                let var = f32_codec::read(r, n, &format!("{what}'s running variances"))?;
                let passes = r.u64()?;
                let stats = Stats { mean, var, passes };
                match k {
                    0 => s.phi_stats = stats,
                    _ => s.theta_stats[k - 1] = stats,
                }
            }
        }
        s.log_alpha = f32_codec::read(r, 1, "log alpha")?[0];
        let b1 = s.settings.adam_beta1;
        s.adam_phi = Adam::decode(r, na, "the actor")?.with_beta1(b1);
        s.adam_theta = [
            Adam::decode(r, nc, "critic 1")?.with_beta1(b1),
            Adam::decode(r, nc, "critic 2")?.with_beta1(b1),
        ];
        s.adam_alpha = Adam::decode(r, 1, "log alpha")?.with_beta1(b1);
        let (od, ad) = (s.obs_dim, s.act_dim);
        s.buffer = ReplayBuffer::decode(r, od, ad, s.settings.buffer_size)?;
        s.steps = r.u64()?;
        if !s.buffer.holds(s.steps) {
            return Err(corrupt(&format!(
                "a replay buffer of {} transitions, which {} steps do not leave",
                s.buffer.len(),
                s.steps
            )));
        }
        s.updates = r.u64()?;
        let mut rng = || -> Result<Rng> {
            let st = [r.u64()?, r.u64()?, r.u64()?, r.u64()?];
            Rng::from_state(st).ok_or_else(|| corrupt("a random generator's state is zero"))
        };
        (s.explore_rng, s.update_rng, s.dropout_rng) = (rng()?, rng()?, rng()?);
        Ok(())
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
mod tests {
    use super::*;

    fn tiny() -> SacSettings {
        SacSettings {
            actor_hidden: vec![8],
            critic_hidden: vec![8, 6],
            batch_size: 5,
            learning_starts: 10,
            buffer_size: 30,
            ..SacSettings::default()
        }
    }

    /// A learner that acted and observed `n` steps of random transitions (3-d states, 2-d actions,
    /// episodes of 7 steps cut by time limits, an occasional terminal state), updating once per
    /// step once it can.
    fn run(mut sac: Sac, n: usize, data_seed: u64) -> Sac {
        let mut rng = Rng::new(data_seed, 99);
        let mut s: Vec<f64> = (0..3).map(|_| rng.normal()).collect();
        for t in 0..n {
            let a = sac.act(&s, true).unwrap();
            let next: Vec<f64> = (0..3).map(|_| rng.normal()).collect();
            let terminal = t % 11 == 10;
            sac.observe(&s, &a, rng.normal(), &next, terminal, t % 7 == 6)
                .unwrap();
            s = next;
            if sac.can_update() {
                sac.update().unwrap();
            }
        }
        sac
    }

    fn bytes(sac: &Sac) -> Vec<u8> {
        let mut w = Writer::new();
        sac.encode(&mut w);
        w.finish().unwrap()
    }

    #[test]
    fn soft_target_and_polyak_match_hand_computed_values() {
        // y = 1 + 0.9 (min(2, 3) - 0.5 (-1)) = 1 + 0.9 * 2.5
        assert_eq!(soft_target(1.0, 0.0, 0.9, 2.0, 3.0, 0.5, -1.0), 3.25);
        assert_eq!(soft_target(1.0, 0.0, 0.9, 3.0, 2.0, 0.5, -1.0), 3.25);
        assert_eq!(soft_target(1.0, 1.0, 0.9, 2.0, 3.0, 0.5, -1.0), 1.0);
        let mut target = [0.0f32, 1.0, -2.0];
        polyak(&mut target, &[1.0, 3.0, -2.0], 0.25);
        assert_eq!(target, [0.25, 1.5, -2.0]);
    }

    #[test]
    fn critic_targets_come_from_the_target_critics_and_the_fresh_action() {
        // Targets and critics differ after some updates; y must use the targets.
        let mut sac = run(Sac::new(3, 2, tiny(), 1).unwrap(), 25, 0);
        sac.buffer
            .sample(&mut sac.update_rng.clone(), 20, &mut sac.work.mb);
        let alpha = 0.7f32;
        let before = sac.clone();
        sac.soft_targets(alpha);
        // By hand: a' = tanh(mu + sigma eps) with the same eps, the targets' Q, the formula.
        let mut upd = before.update_rng.clone();
        let mb = &before.work.mb;
        let mut tape = Tape::default();
        let out = before
            .actor
            .forward(&before.phi, &mb.next_obs, 20, None, &mut tape)
            .to_vec();
        let (mut a, mut lp) = (vec![0.0; 40], vec![0.0; 20]);
        let eps: Vec<f32> = (0..40).map(|_| upd.normal() as f32).collect();
        squashed::sample(&out, &eps, 2, &mut a, &mut lp);
        let mut sa = Vec::new();
        concat_rows(&mb.next_obs, 3, &a, 2, &mut sa);
        let q1 = before
            .critic
            .forward(&before.theta_bar[0], &sa, 20, None, &mut tape)
            .to_vec();
        let q2 = before
            .critic
            .forward(&before.theta_bar[1], &sa, 20, None, &mut tape)
            .to_vec();
        assert_ne!(before.theta_bar[0], before.theta[0]);
        for k in 0..20 {
            let want =
                mb.reward[k] + 0.99 * (1.0 - mb.terminal[k]) * (q1[k].min(q2[k]) - alpha * lp[k]);
            assert!(
                (sac.work.y[k] - want).abs() < 1e-5,
                "{k}: {} vs {want}",
                sac.work.y[k]
            );
        }
        assert!(
            mb.terminal.contains(&1.0),
            "the minibatch has a terminal state"
        );
    }

    /// A forward pass in f64 of one input row through an MLP without LayerNorm or dropout, read
    /// from the flat layout [`Mlp`] documents (per layer `W`, `n_in x n_out` input-major, then `b`;
    /// ReLU after each hidden layer).
    fn mlp_f64(params: &[f32], sizes: &[usize], x: &[f64]) -> Vec<f64> {
        let (mut h, mut at) = (x.to_vec(), 0);
        for (l, pair) in sizes.windows(2).enumerate() {
            let (n_in, n_out) = (pair[0], pair[1]);
            let (w, b) = (&params[at..], &params[at + n_in * n_out..][..n_out]);
            at += n_in * n_out + n_out;
            let mut y: Vec<f64> = b.iter().map(|&v| v as f64).collect();
            for (i, hi) in h.iter().enumerate() {
                for (j, yj) in y.iter_mut().enumerate() {
                    *yj += hi * w[i * n_out + j] as f64;
                }
            }
            if l + 2 < sizes.len() {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            h = y;
        }
        assert_eq!(at, params.len(), "sizes of another network");
        h
    }

    /// `a = tanh(mu + sigma eps)` and `log pi(a|s) = sum log N(u; mu, sigma) - log(1 - tanh(u)^2)`
    /// in f64 from an actor's output row `[mu | log sigma]` (log sigma clamped to [-20, 2]).
    fn squashed_f64(out: &[f64], eps: &[f32]) -> (Vec<f64>, f64) {
        let ad = eps.len();
        let (mut a, mut log_pi) = (Vec::new(), 0.0);
        for i in 0..ad {
            let (ls, e) = (out[ad + i].clamp(-20.0, 2.0), eps[i] as f64);
            let u = out[i] + ls.exp() * e;
            a.push(u.tanh());
            let log_normal = -0.5 * e * e - ls - 0.5 * std::f64::consts::TAU.ln();
            log_pi += log_normal - (1.0 - u.tanh().powi(2)).ln();
        }
        (a, log_pi)
    }

    #[test]
    fn updates_match_an_f64_reference_of_the_soft_targets_and_the_temperature_steps() {
        // 3-d states, 2-d actions; actor 3-8-4, critics 5-8-6-1, a minibatch of 32.
        let (actor, critic) = ([3, 8, 4], [5, 8, 6, 1]);
        let b = 32;
        let settings = SacSettings {
            batch_size: b,
            learning_starts: 20,
            alpha_lr: 0.01,
            ..tiny()
        };
        let (gamma, h_bar) = (settings.gamma, -2.0);
        // 19 random steps (one terminal), then a terminal one: the first update is due.
        let mut sac = run(Sac::new(3, 2, settings, 12).unwrap(), 19, 3);
        sac.observe(&[0.3, -0.1, 0.2], &[0.5, -0.5], 1.5, &[1.0; 3], true, false)
            .unwrap();
        // Twin 2 near twin 1 (critics and targets), so that each is the smaller on some rows.
        let mut noise = Rng::new(0, 1);
        for theta in [&mut sac.theta, &mut sac.theta_bar] {
            theta[1] = theta[0]
                .iter()
                .map(|x| x + 0.05 * noise.normal() as f32)
                .collect();
        }
        // Adam on log alpha in f64 (Kingma and Ba's Algorithm 1), from log alpha = ln 1 = 0.
        let (b1, b2, lr) = (0.9f64, 0.999f64, 0.01f64);
        let (mut m, mut v, mut log_alpha) = (0.0, 0.0, 0.0);
        for t in 1..=3 {
            let before = sac.clone();
            let stats = sac.update().unwrap();
            let mb = &sac.work.mb;
            // The update's draws, in order: the minibatch, eps for a' ~ pi(.|s'), eps for the
            // actor's a ~ pi(.|s).
            let mut draws = before.update_rng.clone();
            before
                .buffer
                .sample(&mut draws, b, &mut Minibatch::default());
            let mut eps = || -> Vec<f32> { (0..2 * b).map(|_| draws.normal() as f32).collect() };
            let (eps_next, eps_now) = (eps(), eps());
            let alpha = (before.log_alpha as f64).exp();
            let (mut terminal_rows, mut rows_of_each_twin) = (0, [0, 0]);
            let (mut drop_terminal_err, mut max_twin_err) = (0.0f64, 0.0f64);
            for k in 0..b {
                // y = r + gamma (1 - d) (min(Q_bar_1, Q_bar_2)(s', a') - alpha log pi(a'|s')).
                let s_next: Vec<f64> = mb.next_obs[3 * k..3 * k + 3]
                    .iter()
                    .map(|&x| x as f64)
                    .collect();
                let out = mlp_f64(&before.phi, &actor, &s_next);
                let (a_next, log_pi) = squashed_f64(&out, &eps_next[2 * k..2 * k + 2]);
                let sa: Vec<f64> = s_next.iter().chain(&a_next).copied().collect();
                let q = [0, 1].map(|i| mlp_f64(&before.theta_bar[i], &critic, &sa)[0]);
                let (r, d) = (mb.reward[k] as f64, mb.terminal[k] as f64);
                let soft = |q_next: f64| q_next - alpha * log_pi;
                let want = r + gamma * (1.0 - d) * soft(q[0].min(q[1]));
                let got = sac.work.y[k] as f64;
                assert!(
                    (got - want).abs() < 1e-4 * (1.0 + want.abs()),
                    "update {t}, row {k}: y {got} vs {want}"
                );
                // What the test would see if the formula lost its (1 - d) or its twin minimum.
                terminal_rows += d as usize;
                rows_of_each_twin[(q[1] < q[0]) as usize] += 1;
                drop_terminal_err =
                    drop_terminal_err.max((r + gamma * soft(q[0].min(q[1])) - want).abs());
                max_twin_err =
                    max_twin_err.max((r + gamma * (1.0 - d) * soft(q[0].max(q[1])) - want).abs());
            }
            assert!(
                terminal_rows > 0 && rows_of_each_twin[0] > 0 && rows_of_each_twin[1] > 0,
                "update {t}: {terminal_rows} terminal rows, {rows_of_each_twin:?} rows where each twin is the smaller"
            );
            assert!(
                drop_terminal_err > 1e-2 && max_twin_err > 1e-2,
                "{drop_terminal_err} {max_twin_err}"
            );

            // The actor's step: log pi on the states with the second draw, J_pi against the
            // critics as they are after their own step.
            let (mut sum_log_pi, mut j_pi) = (0.0, 0.0);
            for k in 0..b {
                let s: Vec<f64> = mb.obs[3 * k..3 * k + 3].iter().map(|&x| x as f64).collect();
                let (a, log_pi) = squashed_f64(
                    &mlp_f64(&before.phi, &actor, &s),
                    &eps_now[2 * k..2 * k + 2],
                );
                let sa: Vec<f64> = s.iter().chain(&a).copied().collect();
                let q = [0, 1].map(|i| mlp_f64(&sac.theta[i], &critic, &sa)[0]);
                sum_log_pi += log_pi;
                j_pi += (alpha * log_pi - q[0].min(q[1])) / b as f64;
            }
            let mean_log_pi = sum_log_pi / b as f64;
            let entropy = stats.entropy.unwrap();
            assert!(
                (entropy + mean_log_pi).abs() < 1e-4 * (1.0 + mean_log_pi.abs()),
                "entropy {entropy} vs {}",
                -mean_log_pi
            );
            let loss = stats.actor_loss.unwrap();
            assert!(
                (loss - j_pi).abs() < 1e-4 * (1.0 + j_pi.abs()),
                "J_pi {loss} vs {j_pi}"
            );
            // The temperature: J(alpha) = E[-alpha (log pi + H_bar)] in log alpha, so its
            // gradient is -(mean log pi + H_bar); Adam's step t on it.
            let g = -(mean_log_pi + h_bar);
            m = b1 * m + (1.0 - b1) * g;
            v = b2 * v + (1.0 - b2) * g * g;
            let m_hat = m / (1.0 - b1.powi(t));
            log_alpha -= lr * m_hat / ((v / (1.0 - b2.powi(t))).sqrt() + 1e-8);
            let got = sac.log_alpha as f64;
            assert!(
                (got - log_alpha).abs() < 1e-6,
                "update {t}: log alpha {got} vs {log_alpha}"
            );
            assert!((stats.alpha - log_alpha.exp()).abs() < 1e-6);
        }
    }

    #[test]
    fn temperature_moves_toward_the_target_entropy() {
        for (target, sign) in [(50.0, 1.0f32), (-50.0, -1.0)] {
            let settings = SacSettings {
                target_entropy: Some(target),
                alpha_lr: 0.01,
                ..tiny()
            };
            let mut sac = run(Sac::new(3, 2, settings, 2).unwrap(), 9, 0);
            sac.observe(&[0.1; 3], &[0.2, 0.3], 1.0, &[0.0; 3], false, false)
                .unwrap();
            assert_eq!(sac.updates(), 0);
            let stats = sac.update().unwrap();
            // J(alpha)'s gradient in log alpha is -(mean log pi + H_bar) = entropy - H_bar; Adam's
            // first step moves log alpha by the learning rate against its sign, from ln 1 = 0.
            let entropy = stats.entropy.unwrap() as f32;
            assert_eq!((entropy - target as f32).signum(), -sign);
            assert!(
                (sac.log_alpha - sign * 0.01).abs() < 1e-6,
                "{}",
                sac.log_alpha
            );
            assert!((stats.alpha - (sign as f64 * 0.01).exp()).abs() < 1e-6);
        }
    }

    /// Central differences of `loss` in each of `params`' first `n` coordinates.
    fn relative_error(
        grad: &[f32],
        params: &[f32],
        n: usize,
        mut loss: impl FnMut(&[f32]) -> f64,
    ) -> f64 {
        let h = 1e-3;
        let (mut diff, mut norm) = (0.0, 0.0);
        for j in 0..n {
            let (mut up, mut down) = (params.to_vec(), params.to_vec());
            up[j] += h;
            down[j] -= h;
            let fd = (loss(&up) - loss(&down)) / (2.0 * h as f64);
            diff += (grad[j] as f64 - fd).powi(2);
            norm += fd * fd;
        }
        (diff / norm).sqrt()
    }

    #[test]
    fn sac_loss_gradients_match_finite_differences() {
        for (layer_norm, dropout) in [(false, 0.0), (true, 0.1)] {
            let settings = SacSettings {
                layer_norm,
                dropout,
                ..tiny()
            };
            let mut sac = run(Sac::new(3, 2, settings, 3).unwrap(), 20, 1);
            // Critic 2 near critic 1, so that each is the smaller on some rows.
            let mut noise = Rng::new(0, 1);
            sac.theta[1] = sac.theta[0]
                .iter()
                .map(|x| x + 0.05 * noise.normal() as f32)
                .collect();
            sac.buffer.sample(&mut sac.update_rng, 16, &mut sac.work.mb);
            sac.soft_targets(0.5);
            let base = sac.clone();

            sac.critic_gradients();
            let n = base.critic.n_params();
            let e = relative_error(&sac.work.q_grad[0], &base.theta[0], n, |p| {
                let mut s = base.clone();
                s.theta[0] = p.to_vec();
                s.critic_gradients().0
            });
            assert!(e < 1e-2, "critic: {e}");

            // alpha = 0.5: the entropy term leads; alpha = 1e-3: the critics' dQ/da leads.
            for alpha in [0.5, 1e-3] {
                let mut sac = base.clone();
                sac.actor_gradients(alpha);
                let n = base.actor.n_params();
                let e = relative_error(&sac.work.pi_grad, &base.phi, n, |p| {
                    let mut s = base.clone();
                    s.phi = p.to_vec();
                    s.actor_gradients(alpha).0 as f64
                });
                let firsts = (0..16)
                    .filter(|&k| sac.work.q[0][k] <= sac.work.q[1][k])
                    .count();
                assert!(
                    (1..16).contains(&firsts),
                    "each critic is the smaller on some rows"
                );
                assert!(e < 1e-2, "actor at alpha {alpha}: {e}");
            }
        }
    }

    #[test]
    fn same_seed_same_bits_and_other_seeds_differ() {
        let a = run(Sac::new(3, 2, tiny(), 4).unwrap(), 40, 0);
        let b = run(Sac::new(3, 2, tiny(), 4).unwrap(), 40, 0);
        assert_eq!(bytes(&a), bytes(&b));
        assert_eq!(a.updates(), 31);
        let c = run(Sac::new(3, 2, tiny(), 5).unwrap(), 40, 0);
        assert_ne!(a.phi, c.phi);
    }

    fn crossq_tiny() -> SacSettings {
        SacSettings {
            batch_norm: true,
            adam_beta1: 0.5,
            actor_every: 3,
            ..tiny()
        }
    }

    impl Sac {
        /// CrossQ's update up to its targets: a minibatch and its next actions; returns alpha.
        fn crossq_targets(&mut self) -> f32 {
            let batch = self.settings.batch_size;
            self.buffer
                .sample(&mut self.update_rng, batch, &mut self.work.mb);
            self.next_actions();
            self.log_alpha.exp()
        }
    }

    #[test]
    fn crossq_targets_come_from_the_critics_own_joint_pass() {
        let mut sac = run(Sac::new(3, 2, crossq_tiny(), 3).unwrap(), 20, 1);
        assert!(
            sac.theta_bar.iter().all(|t| t.is_empty()),
            "no target critics"
        );
        // 20 steps, updates from step 10: 11 critic passes, and the actor's every 3rd update.
        assert_eq!(sac.updates(), 11);
        assert!(sac.theta_stats.iter().all(|st| st.passes == 11));
        assert_eq!(sac.phi_stats.passes, 3);
        let before = sac.clone();
        let alpha = sac.crossq_targets();
        let (loss, _) = sac.joint_critic_forward(alpha);
        let w = &sac.work;
        let (b, gamma) = (w.mb.len, sac.settings.gamma as f32);
        // Each critic again on the same 2B rows with its statistics as they were: its second
        // half gives the targets, its first half the loss.
        let mut joint = Vec::new();
        concat_rows(&w.mb.obs, 3, &w.mb.act, 2, &mut joint);
        let mut next = Vec::new();
        concat_rows(&w.mb.next_obs, 3, &w.a_pi, 2, &mut next);
        joint.extend_from_slice(&next);
        let q: Vec<Vec<f32>> = (0..2)
            .map(|i| {
                let mut stats = before.theta_stats[i].clone();
                let bn = Some(Mode::training(&mut stats));
                let mut tape = Tape::default();
                let theta = &before.theta[i];
                let out = sac
                    .critic
                    .forward_with(theta, &joint, 2 * b, None, bn, &mut tape);
                assert_eq!(
                    stats, sac.theta_stats[i],
                    "the statistics moved once, by this pass"
                );
                out.to_vec()
            })
            .collect();
        let mut expect_loss = 0.0;
        for k in 0..b {
            let (r, d) = (w.mb.reward[k], w.mb.terminal[k]);
            let next_q = q[0][b + k].min(q[1][b + k]);
            let y = r + gamma * (1.0 - d) * (next_q - alpha * w.log_pi[k]);
            assert!(
                (w.y[k] - y).abs() <= 1e-5 * (1.0 + y.abs()),
                "{k}: {} vs {y}",
                w.y[k]
            );
            for qi in &q {
                expect_loss += 0.5 * ((qi[k] - y) as f64).powi(2) / b as f64;
            }
        }
        assert!((loss - expect_loss).abs() < 1e-5 * (1.0 + expect_loss));
        // The loss's gradient lies on the first half alone.
        assert!(w
            .dq
            .iter()
            .all(|dq| dq.len() == 2 * b && dq[b..].iter().all(|&g| g == 0.0)));
    }

    #[test]
    fn crossq_critic_gradients_match_finite_differences_through_the_batch_statistics() {
        let mut sac = run(Sac::new(3, 2, crossq_tiny(), 4).unwrap(), 16, 2);
        let alpha = sac.crossq_targets();
        let stats = sac.theta_stats.clone();
        sac.joint_critic_forward(alpha);
        sac.critic_backward();
        let (y, sa, b) = (sac.work.y.clone(), sac.work.sa.clone(), sac.work.mb.len);
        // J_Q of critic 1 with the targets y held fixed, as a function of its parameters.
        let loss = |theta: &[f32]| -> f64 {
            let mut st = stats[0].clone();
            let bn = Some(Mode::training(&mut st));
            let mut tape = Tape::default();
            let q = sac
                .critic
                .forward_with(theta, &sa, 2 * b, None, bn, &mut tape);
            q[..b]
                .iter()
                .zip(&y)
                .map(|(q, y)| 0.5 * ((q - y) as f64).powi(2) / b as f64)
                .sum()
        };
        let theta = sac.theta[0].clone();
        let (analytic, h) = (&sac.work.q_grad[0], 1e-3f32);
        let mut err = (0.0f64, 0.0f64);
        for i in 0..theta.len() {
            let (mut plus, mut minus) = (theta.clone(), theta.clone());
            plus[i] += h;
            minus[i] -= h;
            let numeric = (loss(&plus) - loss(&minus)) / (2.0 * h as f64);
            err.0 += (analytic[i] as f64 - numeric).powi(2);
            err.1 += numeric.powi(2);
        }
        let rel = (err.0 / err.1).sqrt();
        assert!(rel < 2e-2, "relative error {rel}");
    }

    #[test]
    fn decoded_learner_continues_bit_for_bit() {
        for settings in [
            tiny(),
            SacSettings {
                dropout: 0.1,
                layer_norm: true,
                actor_every: 3,
                ..tiny()
            },
            crossq_tiny(),
        ] {
            // Mid-run: the ring has wrapped (buffer 30 < 45 steps) and Adam has moments.
            let sac = run(Sac::new(3, 2, settings, 6).unwrap(), 45, 0);
            let saved = bytes(&sac);
            let mut r = Reader::open(&saved).unwrap();
            let loaded = Sac::decode(&mut r).unwrap();
            r.done().unwrap();
            assert_eq!(bytes(&loaded), saved);
            let (a, b) = (run(sac, 30, 7), run(loaded, 30, 7));
            assert_eq!(bytes(&a), bytes(&b));
        }
        let mut bad = bytes(&Sac::new(3, 2, tiny(), 0).unwrap());
        bad.truncate(bad.len() - 9);
        assert!(Reader::open(&bad).is_err());
    }

    #[test]
    fn exploration_noise_does_not_depend_on_the_updates() {
        let mut with = Sac::new(3, 2, tiny(), 8).unwrap();
        let mut without = with.clone();
        let s = [0.1, -0.2, 0.3];
        for t in 0..30 {
            let a = with.act(&s, true).unwrap();
            without.act(&s, true).unwrap();
            with.observe(&s, &a, 1.0, &s, false, false).unwrap();
            without.observe(&s, &a, 1.0, &s, false, false).unwrap();
            if t >= 10 {
                with.update().unwrap();
            }
        }
        assert_eq!(with.explore_rng, without.explore_rng);
        // Before learning_starts: uniform actions within the bound; the mean action is tanh(mu).
        let mut sac = Sac::new(
            3,
            2,
            SacSettings {
                action_bound: 2.0,
                ..tiny()
            },
            0,
        )
        .unwrap();
        let acts: Vec<f64> = (0..50).flat_map(|_| sac.act(&s, true).unwrap()).collect();
        assert!(acts.iter().all(|a| a.abs() <= 2.0) && acts.iter().any(|a| a.abs() > 1.0));
        let mean = sac.act(&s, false).unwrap();
        assert_eq!(mean, sac.act(&s, false).unwrap());
        assert!(mean.iter().all(|a| a.abs() < 2.0));
    }

    #[test]
    fn terminal_states_are_stored_and_truncations_bootstrap() {
        let mut sac = Sac::new(3, 2, tiny(), 0).unwrap();
        let s = [0.0; 3];
        sac.observe(&s, &[0.5, -0.5], 1.0, &s, true, false).unwrap();
        sac.observe(&s, &[0.5, -0.5], 1.0, &s, false, true).unwrap();
        let mut mb = Minibatch::default();
        let (mut terminals, mut rng) = ([0usize; 2], Rng::new(0, 0));
        for _ in 0..50 {
            sac.buffer.sample(&mut rng, 1, &mut mb);
            terminals[(mb.terminal[0] == 1.0) as usize] += 1;
        }
        assert!(terminals[0] > 0 && terminals[1] > 0, "{terminals:?}");
    }

    #[test]
    fn bad_input_and_usage_are_errors() {
        assert!(matches!(Sac::new(0, 2, tiny(), 0), Err(Error::Setting(_))));
        assert!(matches!(
            Sac::new(
                3,
                2,
                SacSettings {
                    gamma: 2.0,
                    ..tiny()
                },
                0
            ),
            Err(Error::Setting(_))
        ));
        let mut sac = Sac::new(3, 2, tiny(), 0).unwrap();
        let s = [0.0; 3];
        let input = |r: Result<()>| matches!(r, Err(Error::Input(_)));
        assert!(matches!(sac.act(&[0.0; 2], true), Err(Error::Input(_))));
        assert!(matches!(
            sac.act(&[0.0, f64::NAN, 0.0], true),
            Err(Error::Input(_))
        ));
        assert!(input(sac.observe(&s, &[0.0], 0.0, &s, false, false)));
        assert!(input(sac.observe(
            &s,
            &[0.0, 0.0],
            f64::INFINITY,
            &s,
            false,
            false
        )));
        assert!(input(sac.observe(&s, &[0.0, 1.5], 0.0, &s, false, false)));
        assert!(input(sac.observe(
            &s,
            &[0.0, 0.0],
            0.0,
            &[0.0, 0.0, f64::NAN],
            false,
            false
        )));
        let huge = [0.0, 1e300, 0.0];
        assert!(input(sac.observe(
            &s,
            &[0.0, 0.0],
            0.0,
            &huge,
            false,
            false
        )));
        assert!(input(sac.observe(
            &s,
            &[0.0, 0.0],
            -1e300,
            &s,
            false,
            false
        )));
        assert!(matches!(sac.act(&huge, false), Err(Error::Input(_))));
        assert_eq!(sac.steps(), 0);
        assert!(matches!(sac.update(), Err(Error::Usage(_))));
    }

    #[test]
    fn divergence_is_an_error() {
        let mut sac = run(Sac::new(3, 2, tiny(), 0).unwrap(), 12, 0);
        sac.theta[0][0] = f32::NAN;
        match sac.update() {
            Err(Error::Diverged(m)) => assert!(m.contains("not finite"), "{m}"),
            other => panic!("{other:?}"),
        }
        // An actor whose output is not finite says so rather than return NaN actions.
        let mu_bias = sac.phi.len() - 4; // the output layer's biases are [mu (2) | log std (2)]
        sac.phi[mu_bias] = f32::NAN;
        assert!(matches!(sac.act(&[1.0; 3], false), Err(Error::Diverged(_))));
    }

    #[test]
    fn a_step_that_would_leave_the_parameters_non_finite_is_not_taken() {
        for settings in [tiny(), crossq_tiny()] {
            let mut sac = run(Sac::new(3, 2, settings, 0).unwrap(), 12, 0);
            // A finite critic weight so large that the critics' outputs overflow f32.
            sac.theta[0][0] = 3e38;
            let before = sac.clone();
            match sac.update() {
                Err(Error::Diverged(m)) => assert!(m.contains("not taken"), "{m}"),
                other => panic!("{other:?}"),
            }
            assert!(sac.is_finite());
            // Nothing learned moved (parameters, moments, statistics, counters): only the
            // generators, which drew the refused minibatch.
            let mut same = sac.clone();
            same.update_rng = before.update_rng.clone();
            same.dropout_rng = before.dropout_rng.clone();
            assert!(bytes(&same) == bytes(&before));
            assert_eq!(sac.updates(), before.updates());
            assert!(sac.act(&[0.5; 3], false).is_ok());
        }
    }
}
