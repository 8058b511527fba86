//! Actor-Critic with Experience Replay (Algorithm 2): the generic engine. An estimator of the
//! form (6) plugs in by giving the terms z_{i,k} and the adjustment of its auxiliary parameters
//! v; the engine draws i and K, computes the truncated density-ratio products and adjusts theta.
use crate::aligned::AlignedVec;
use crate::codec::{Reader, Writer};
use crate::database::{Database, End};
use crate::error::{Error, Result};
use crate::kernels::Simd;
use crate::learner::{check_network_sizes, Build, GaussianActor, Learner, ReplayStats, Transition};
use crate::network::{Forward, Mlp};
use crate::policy::Gaussian;
use crate::rng::Rng;
use crate::settings::Settings;
use std::time::Instant;

/// The engine's settings (Algorithm 2 and eq. (6)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplaySettings {
    pub alpha: f64,
    pub rho: f64,
    pub b: f64,
    pub beta_theta: f64,
    /// H: the step sizes' half-life in replays [ours] (0: constant)
    pub step_halflife: f64,
    /// n0: replays at the constant step before the decrease begins [ours] (0: from the first)
    pub step_decay_start: f64,
    /// the share of replays that also step the actor [ours] (1: all, the paper)
    pub actor_share: f64,
    /// lambda_w: each replay shrinks the parameters it stepped by 1 - lambda_w times its step
    /// factor [ours] (0: no decay, the paper)
    pub weight_decay: f64,
    /// n_w: replays before the weight decay begins [ours] (0: from the first)
    pub weight_decay_start: f64,
    /// kappa_mu: each actor step also steps down kappa_mu / 2 sum_d max(0, |mu_d| - mu_max)^2
    /// at the replayed state [ours] (0: none, the paper)
    pub mean_penalty: f64,
    /// mu_max: the bound of the policy's mean that `mean_penalty` enforces [ours]
    pub mean_bound: f64,
}

impl ReplaySettings {
    pub fn of(settings: &Settings) -> Self {
        ReplaySettings {
            alpha: settings.value("alpha"),
            rho: settings.value("rho"),
            b: settings.value("b"),
            beta_theta: settings.value("beta_theta"),
            step_halflife: settings.value("step_halflife"),
            step_decay_start: settings.value("step_decay_start"),
            // OLPOMDP, without a critic, steps the actor on every replay
            actor_share: settings.get("actor_replay_share").unwrap_or(1.0),
            weight_decay: settings.value("weight_decay"),
            weight_decay_start: settings.value("weight_decay_start"),
            mean_penalty: settings.value("mean_penalty"),
            mean_bound: settings.value("mean_bound"),
        }
    }

    /// The factor H / (H + max(0, n - n0)) of both step sizes after `n` replays [ours]: the
    /// paper's constant steps for the first n0 replays (the take-off), then a harmonic decrease
    /// (steps summing to infinity, their squares to a finite value, as stochastic approximation
    /// asks); 1 at every n where H = 0 (the paper's constant steps).
    pub fn step_factor(&self, n: u64) -> f64 {
        let h = self.step_halflife;
        if h == 0.0 {
            1.0
        } else {
            h / (h + (n as f64 - self.step_decay_start).max(0.0))
        }
    }

    /// lambda_w at replay `n` (from 0) [ours]: 0 for the first n_w replays, which take off
    /// without the decay.
    pub fn weight_decay_at(&self, n: u64) -> f64 {
        if (n as f64) < self.weight_decay_start {
            0.0
        } else {
            self.weight_decay
        }
    }

    /// Whether replay `n` (from 0) steps the actor as well as the critic [ours]: evenly spread,
    /// floor(share (n + 1)) replays of the first n + 1 do; every one where share = 1.
    pub fn steps_actor(&self, n: u64) -> bool {
        let share = self.actor_share;
        share == 1.0 || (share * (n + 1) as f64).floor() > (share * n as f64).floor()
    }
}

/// `out_d = clip(mu_d, -bound, bound) - mu_d`, minus the gradient of the mean penalty's
/// `max(0, |mu_d| - bound)^2 / 2`; whether any is not zero.
pub fn mean_excess(mu: &[f64], bound: f64, out: &mut [f64]) -> bool {
    let mut any = false;
    for (o, &m) in out.iter_mut().zip(mu) {
        *o = m.clamp(-bound, bound) - m;
        any |= *o != 0.0;
    }
    any
}

/// nu(t) = min(c0, floor(c1 t)) replays after the t-th step [floor: ours]. The tiny relative
/// nudge keeps products such as 0.3 * 30 = 8.999... from rounding down a whole step.
pub fn replays_per_step(c0: usize, c1: f64, t: u64) -> u64 {
    let ramp = (c1 * t as f64 * (1.0 + 1e-12)).floor();
    ramp.min(c0 as f64) as u64
}

/// The stretch of the database one replay reads: tuples i, i+1, ..., i+len-1 and the state after
/// the last one.
#[derive(Clone, Debug, Default)]
pub struct Window {
    /// terms of the sum
    pub len: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// whether the action (and its behaviour density) of tuple i+len follows the `len` actions
    /// of the window's own tuples: what a chi = 1 estimator reads
    pub next_action: bool,
    /// `len + 1` states: s_i, ..., s_{i+len-1}, then s_{i+len} (the next state of the last tuple)
    pub states: Vec<f64>,
    pub actions: Vec<f64>,
    pub rewards: Vec<f64>,
    pub behaviour_logp: Vec<f64>,
    /// whether the last tuple's next state is terminal (its value is then 0)
    pub ends_terminal: bool,
}

impl Window {
    fn gather(&mut self, db: &Database, i: u64, len: usize, next_action: bool) {
        self.len = len;
        self.next_action = next_action;
        self.obs_dim = db.state_at(0).len();
        self.act_dim = db.action_at(0).len();
        self.states.clear();
        self.actions.clear();
        self.rewards.clear();
        self.behaviour_logp.clear();
        // The window is one run of the ring, or two where it wraps: copy runs, not rows.
        let first = db.slot(i);
        let head = len.min(db.capacity() - first);
        let mut last = first;
        for (start, n) in [(first, head), (0, len - head)] {
            if n > 0 {
                let run = db.run(start, n);
                self.states.extend_from_slice(run.states);
                self.actions.extend_from_slice(run.actions);
                self.rewards.extend_from_slice(run.rewards);
                self.behaviour_logp.extend_from_slice(run.behaviour_logp);
                last = start + n - 1;
            }
        }
        // Within a trial s_{t+1} is the next tuple's state; the last one comes from its own tuple.
        self.states.extend_from_slice(db.next_state_at(last));
        self.ends_terminal = db.end_at(last) == End::Terminal;
        if next_action {
            let next = db.next_slot(last);
            self.actions.extend_from_slice(db.action_at(next));
            self.behaviour_logp.push(db.behaviour_logp_at(next));
        }
    }
}

/// An estimator of the form (6): the actor direction G_i is the policy score, z_{i,k} and the
/// adjustment of the auxiliary parameters v are the estimator's.
pub trait Estimator: Clone + std::fmt::Debug + Send + Sync + 'static {
    /// The inputs and hidden units of the critic, for the estimators that have one.
    fn critic_shape(obs_dim: usize, act_dim: usize, settings: &Settings) -> Option<(usize, usize)>;
    /// The estimator with `critic` (initialised from the shape above) and `settings`.
    fn build(critic: Option<Mlp>, settings: &Settings) -> Result<Self>;
    /// Its critic, with the target its sums bootstrap from, if it has one.
    fn critic(&self) -> Option<&Critic> {
        None
    }
    /// Its critic, to step it or read it from a checkpoint.
    fn critic_mut(&mut self) -> Option<&mut Critic> {
        None
    }
    /// Whether its critic is of the state alone, V(s; v).
    fn critic_of_state(&self) -> bool {
        false
    }
    /// chi of eq. (6): 1 where z_{i,k} depends on a_{i+k+1}, so that the density-ratio product
    /// of term k runs to k + 1 and a sum stops where that action is not known.
    fn chi(&self) -> usize {
        0
    }
    /// z_{i,k} for k = 0..window.len, written to `z`.
    fn terms(&mut self, simd: Simd, window: &Window, z: &mut Vec<f64>);
    /// Alg. 2, steps 8-9: v := v + beta_v psi_i^r, where psi_i^r = G^v_i SUM, with beta_v
    /// times `step`, the replay's factor of the step sizes.
    fn adjust(&mut self, simd: Simd, window: &Window, sum: f64, step: f64);
    /// What the actor's sum adds to SUM's first term, unweighted (0 but for a critic of state and
    /// action, whose own value of a_i must not be the actor's baseline). `mu` is mu(s_i).
    fn actor_correction(&mut self, _simd: Simd, _window: &Window, _mu: &[f64]) -> f64 {
        0.0
    }
}

/// The database plus the scratch buffers of a replay.
#[derive(Clone, Debug)]
pub struct ReplayEngine {
    pub db: Database,
    window: Window,
    actor_fwd: Forward,
    z: Vec<f64>,
    ln_products: Vec<f64>,
    weights: Vec<f64>,
    delta: Vec<f64>,
    g: Vec<f64>,
}

impl ReplayEngine {
    pub fn new(db: Database) -> Self {
        ReplayEngine {
            db,
            window: Window::default(),
            actor_fwd: Forward::default(),
            z: Vec::new(),
            ln_products: Vec::new(),
            weights: Vec::new(),
            delta: Vec::new(),
            g: Vec::new(),
        }
    }

    /// Replay number `replay` (from 0 in the run), Alg. 2 steps 5-9 (Alg. 3 for Replaying BAC):
    /// its step sizes times [`ReplaySettings::step_factor`], the actor's steps 6-7 only where
    /// [`ReplaySettings::steps_actor`], the weight decay [`ReplaySettings::weight_decay_at`].
    /// The database must not be empty.
    #[allow(clippy::too_many_arguments)]
    pub fn replay_once<E: Estimator>(
        &mut self,
        simd: Simd,
        actor: &mut Mlp,
        policy: &Gaussian,
        estimator: &mut E,
        settings: &ReplaySettings,
        replay: u64,
        rng: &mut Rng,
        stats: &mut ReplayStats,
    ) {
        let step = settings.step_factor(replay);
        let (actor_steps, decay) = (
            settings.steps_actor(replay),
            settings.weight_decay_at(replay),
        );
        // Step 5: draw i uniformly among the tuples the database holds [ours: fewer than N early].
        let i = self.db.oldest() + rng.below(self.db.len() as u64);
        // Alg. 3: draw K ~ Geom(rho).
        let k = rng.geometric(settings.rho);
        let sum = self.replayed_sum(simd, actor, policy, estimator, settings, i, k, stats);
        if self.window.len == 0 {
            return; // a chi = 1 sum from a tuple with no next action has no terms
        }
        if actor_steps {
            let beta_theta = settings.beta_theta * step;
            self.step_actor(simd, actor, policy, estimator, beta_theta, sum);
            if settings.mean_penalty > 0.0 {
                self.step_mean_penalty(simd, actor, settings, beta_theta);
            }
        }
        // Steps 8-9: v := v + beta_v G^v_i SUM.
        estimator.adjust(simd, &self.window, sum, step);
        // [ours] Weight decay: the networks just stepped shrink toward 0, a step of the penalty
        // lambda_w |w|^2 / 2 (with the replay's step factor), so that their norms cannot grow
        // without bound at many replays per step.
        if decay > 0.0 {
            let keep = 1.0 - decay * step;
            if actor_steps {
                actor.scale(keep);
            }
            if let Some(critic) = estimator.critic_mut() {
                critic.net.scale(keep);
            }
        }
    }

    /// Alg. 2, steps 6-7: theta := theta + beta_theta grad_theta ln pi(a_i; s_i, theta) SUM,
    /// over the window and the actor's pass that `replayed_sum` left.
    fn step_actor<E: Estimator>(
        &mut self,
        simd: Simd,
        actor: &mut Mlp,
        policy: &Gaussian,
        estimator: &mut E,
        beta_theta: f64,
        sum: f64,
    ) {
        let (n_in, act_dim) = (actor.n_in, actor.n_out);
        let mu = &self.actor_fwd.y[..act_dim];
        let actor_sum = sum + self.weights[0] * estimator.actor_correction(simd, &self.window, mu);
        self.delta.resize(act_dim, 0.0);
        policy.score_wrt_mean(
            &self.window.actions[..act_dim],
            &self.actor_fwd.y[..act_dim],
            &mut self.delta,
        );
        actor.step_along_gradient(
            simd,
            &self.window.states[..n_in],
            &self.actor_fwd,
            0,
            &self.delta,
            beta_theta * actor_sum,
            &mut self.g,
        );
    }

    /// [ours] A step down the penalty kappa_mu / 2 sum_d max(0, |mu_d(s_i)| - mu_max)^2 with the
    /// actor's step size, from the actor's pass that `replayed_sum` left: the policy's mean
    /// cannot drift far past the actions the robot can take, where every action it draws is
    /// clipped alike and the replayed gradients no longer tell the directions apart. No step
    /// (the paper's bits) while the mean is within the bound.
    fn step_mean_penalty(
        &mut self,
        simd: Simd,
        actor: &mut Mlp,
        settings: &ReplaySettings,
        beta_theta: f64,
    ) {
        let (n_in, act_dim) = (actor.n_in, actor.n_out);
        self.delta.resize(act_dim, 0.0);
        let mu = &self.actor_fwd.y[..act_dim];
        if !mean_excess(mu, settings.mean_bound, &mut self.delta) {
            return;
        }
        actor.step_along_gradient(
            simd,
            &self.window.states[..n_in],
            &self.actor_fwd,
            0,
            &self.delta,
            beta_theta * settings.mean_penalty,
            &mut self.g,
        );
    }

    /// SUM of eq. (6) for tuple i and a drawn K, with the current parameters:
    /// `sum_{k=0..K} alpha^k z_{i,k} min(prod_{j=0..k} pi(a_{i+j}; s_{i+j}, theta) / pi_behaviour, b)`,
    /// the sum stopped at a trial's end and at the newest tuple. Leaves the window and the
    /// actor's forward pass over it in the engine, for the update that follows.
    #[allow(clippy::too_many_arguments)]
    pub fn replayed_sum<E: Estimator>(
        &mut self,
        simd: Simd,
        actor: &Mlp,
        policy: &Gaussian,
        estimator: &mut E,
        settings: &ReplaySettings,
        i: u64,
        k: u64,
        stats: &mut ReplayStats,
    ) -> f64 {
        let chi = estimator.chi();
        let len = if chi == 0 {
            self.db.terms_from(i, k)
        } else {
            self.db.terms_with_next_action_from(i, k)
        };
        stats.replays += 1;
        stats.k_drawn += k;
        stats.age += self.db.newest() - i;
        if (len as u64) < k.saturating_add(1) {
            match self.stop_of(i, len, chi) {
                End::Continues => stats.stopped_at_newest += 1,
                _ => stats.stopped_at_trial_end += 1,
            }
        }
        if len == 0 {
            self.window.len = 0;
            return 0.0;
        }
        let next_action = chi == 1 && self.db.end(i + len as u64 - 1) != End::Terminal;
        self.window.gather(&self.db, i, len, next_action);
        let acted = len + next_action as usize;
        let (n_in, act_dim) = (actor.n_in, actor.n_out);
        actor.forward(
            simd,
            &self.window.states[..acted * n_in],
            &mut self.actor_fwd,
        );

        // The cumulative products of density ratios, in logs (no overflow).
        self.ln_products.clear();
        let mut ln_product = 0.0;
        for j in 0..acted {
            let a = &self.window.actions[j * act_dim..(j + 1) * act_dim];
            let mu = &self.actor_fwd.y[j * act_dim..(j + 1) * act_dim];
            ln_product += policy.log_density(a, mu) - self.window.behaviour_logp[j];
            self.ln_products.push(ln_product);
        }
        // Term k weighs its z by the product up to j = k + chi, capped at b.
        let ln_b = settings.b.ln();
        self.weights.clear();
        let mut first_capped = None;
        for k in 0..len {
            let ln_p = self.ln_products[(k + chi).min(acted - 1)];
            if ln_p > ln_b {
                stats.capped += 1;
                first_capped.get_or_insert(k);
            }
            self.weights.push(ln_p.min(ln_b).exp());
        }
        if let Some(k) = first_capped {
            stats.capped_replays += 1;
            stats.first_capped_k += k as u64;
        }
        stats.ln_product_last += self.ln_products[(len - 1 + chi).min(acted - 1)];

        estimator.terms(simd, &self.window, &mut self.z);
        let mut sum = 0.0;
        let mut alpha_k = 1.0;
        for (z, w) in self.z.iter().zip(&self.weights) {
            sum += alpha_k * z * w;
            alpha_k *= settings.alpha;
            stats.abs_z += z.abs();
        }
        stats.terms += len as u64;
        sum
    }

    /// How the tuple that stopped a sum of `len` terms from `i` early ends: `Continues` where
    /// it is the newest tuple inside a trial, else the trial's end (for chi = 1 the tuple after
    /// the last term where that term is not terminal: its action is the one missing).
    fn stop_of(&self, i: u64, len: usize, chi: usize) -> End {
        let last = i + len as u64;
        let stop = if chi == 0 || (len > 0 && self.db.end(last - 1) == End::Terminal) {
            last - 1
        } else {
            last
        };
        self.db.end(stop)
    }
}

/// The critic values a replayed sum bootstraps from [ours]: those of every state of the window
/// after its first (s_{i+1}, ..., s_{i+len}: inside the truncated sum and at its end), from a
/// slowly moving copy of the critic, `target <- (1 - tau) target + tau critic` once per control
/// step, so that the critic does not chase its own bootstrapped values. The critic's own value
/// at s_i, the one its step corrects, stays the critic's. With tau = 1 the target is the critic
/// itself (the paper): no copy is kept.
#[derive(Clone, Debug)]
pub struct Target {
    pub tau: f64,
    /// the copy, where tau < 1
    pub net: Option<Mlp>,
    fwd: Forward,
}

impl Target {
    /// The critic itself (tau = 1, the paper).
    pub fn critic_itself() -> Self {
        Target {
            tau: 1.0,
            net: None,
            fwd: Forward::default(),
        }
    }

    /// The target of `critic` at rate `tau`: a copy of it where tau < 1.
    pub fn of(critic: &Mlp, tau: f64) -> Result<Self> {
        let net = if tau < 1.0 {
            let what = "the target critic's parameters";
            let mut params = AlignedVec::zeros(critic.params.len(), what)?;
            params.copy_from_slice(&critic.params);
            Some(Mlp { params, ..*critic })
        } else {
            None
        };
        Ok(Target {
            tau,
            net,
            ..Self::critic_itself()
        })
    }

    /// Once per control step: target <- (1 - tau) target + tau critic.
    pub fn follow(&mut self, critic: &Mlp) {
        if let Some(target) = &mut self.net {
            let tau = self.tau;
            for (t, c) in target.params.iter_mut().zip(critic.params.iter()) {
                *t = (1.0 - tau) * *t + tau * c;
            }
        }
    }

    /// target := critic.
    pub fn reset(&mut self, critic: &Mlp) {
        if let Some(target) = &mut self.net {
            target.params.copy_from_slice(&critic.params);
        }
    }

    /// The critic's value at the first of `inputs` (rows of its inputs) and the values
    /// bootstrapped from at the others: the target's where it is a copy, else all from one
    /// batched pass of the critic. Leaves the critic's pass over the first row in `fwd`.
    pub fn values<'a>(
        &'a mut self,
        simd: Simd,
        critic: &Mlp,
        inputs: &[f64],
        fwd: &'a mut Forward,
    ) -> (f64, &'a [f64]) {
        let n_in = critic.n_in;
        let rows = inputs.len() / n_in;
        match &self.net {
            None => {
                critic.forward(simd, inputs, fwd);
                (fwd.y[0], &fwd.y[1..rows])
            }
            Some(target) => {
                critic.forward(simd, &inputs[..n_in], fwd);
                if rows == 1 {
                    return (fwd.y[0], &[]);
                }
                target.forward(simd, &inputs[n_in..], &mut self.fwd);
                (fwd.y[0], &self.fwd.y[..rows - 1])
            }
        }
    }
}

/// The critic of the estimators that have one: its network, discount and step size, and the
/// target its sums bootstrap from.
#[derive(Clone, Debug)]
pub struct Critic {
    pub net: Mlp,
    pub gamma: f64,
    pub beta_v: f64,
    pub target: Target,
    /// the critic's pass over the replayed first row, which its step differentiates
    fwd: Forward,
    g: Vec<f64>,
}

impl Critic {
    /// With the critic as its own target (the paper).
    pub fn new(net: Mlp, gamma: f64, beta_v: f64) -> Self {
        Critic {
            net,
            gamma,
            beta_v,
            target: Target::critic_itself(),
            fwd: Forward::default(),
            g: Vec::new(),
        }
    }

    /// With the discount, step size and target rate of `s`.
    fn of(net: Mlp, s: &Settings) -> Result<Self> {
        let target = Target::of(&net, s.value("target_tau"))?;
        Ok(Critic {
            target,
            ..Critic::new(net, s.value("gamma"), s.value("beta_v"))
        })
    }

    /// The critic's value at the first row of `inputs` and the values bootstrapped from at the
    /// others ([`Target::values`]).
    fn values(&mut self, simd: Simd, inputs: &[f64]) -> (f64, &[f64]) {
        self.target.values(simd, &self.net, inputs, &mut self.fwd)
    }

    /// v := v + beta_v step grad_v (the critic at `first`, the first row of the last
    /// [`Critic::values`]) SUM.
    fn step(&mut self, simd: Simd, first: &[f64], sum: f64, step: f64) {
        let scale = self.beta_v * step * sum;
        let net = &mut self.net;
        net.step_along_gradient(simd, first, &self.fwd, 0, &[1.0], scale, &mut self.g);
    }
}

/// Replaying BAC's estimator (Algorithm 3): z_{i,k} = d_{i+k}, the temporal difference of the
/// critic V(s; v), and G^v_i = grad_v V(s_i; v).
#[derive(Clone, Debug)]
pub struct ReplayingBac {
    pub critic: Critic,
}

impl ReplayingBac {
    /// With the critic as its own target (the paper).
    pub fn new(critic: Mlp, gamma: f64, beta_v: f64) -> Self {
        ReplayingBac {
            critic: Critic::new(critic, gamma, beta_v),
        }
    }
}

impl Estimator for ReplayingBac {
    fn critic_shape(obs_dim: usize, _: usize, settings: &Settings) -> Option<(usize, usize)> {
        Some((obs_dim, settings.count("critic_hidden")))
    }
    fn build(critic: Option<Mlp>, s: &Settings) -> Result<Self> {
        let critic = critic.expect("a critic of critic_shape");
        Ok(ReplayingBac {
            critic: Critic::of(critic, s)?,
        })
    }
    fn critic(&self) -> Option<&Critic> {
        Some(&self.critic)
    }
    fn critic_mut(&mut self) -> Option<&mut Critic> {
        Some(&mut self.critic)
    }
    fn critic_of_state(&self) -> bool {
        true
    }

    fn terms(&mut self, simd: Simd, w: &Window, z: &mut Vec<f64>) {
        // V(s_i; v), and V over s_{i+1} .. s_{i+len} from the target: one batched pass where
        // the target is the critic.
        let gamma = self.critic.gamma;
        let (v_i, v_after) = self.critic.values(simd, &w.states);
        z.clear();
        for k in 0..w.len {
            let v_k = if k == 0 { v_i } else { v_after[k - 1] };
            let terminal = k + 1 == w.len && w.ends_terminal;
            let v_next = if terminal { 0.0 } else { v_after[k] };
            // d_{i+k} = r_{i+k} + gamma V(s_{i+k+1}; v) - V(s_{i+k}; v)
            z.push(w.rewards[k] + gamma * v_next - v_k);
        }
    }

    fn adjust(&mut self, simd: Simd, w: &Window, sum: f64, step: f64) {
        // Alg. 3, step 9: v := v + beta_v grad_v V(s_i; v) SUM
        let n_in = self.critic.net.n_in;
        self.critic.step(simd, &w.states[..n_in], sum, step);
    }
}

/// OLPOMDP (Baxter and Bartlett) as an estimator of the form (6): no critic, z_{i,k} = r_{i+k},
/// alpha rho its discount.
#[derive(Clone, Copy, Debug, Default)]
pub struct Olpomdp;

impl Estimator for Olpomdp {
    fn critic_shape(_: usize, _: usize, _: &Settings) -> Option<(usize, usize)> {
        None
    }
    fn build(_: Option<Mlp>, _: &Settings) -> Result<Self> {
        Ok(Olpomdp)
    }

    fn terms(&mut self, _simd: Simd, w: &Window, z: &mut Vec<f64>) {
        z.clear();
        z.extend_from_slice(&w.rewards[..w.len]);
    }

    fn adjust(&mut self, _simd: Simd, _w: &Window, _sum: f64, _step: f64) {}
}

/// An actor-critic with a critic of state and action, Q(s, a; v) (the chi = 1 case of eq. (6)):
/// z_{i,k} = r_{i+k} + gamma Q(s_{i+k+1}, a_{i+k+1}; v) - Q(s_{i+k}, a_{i+k}; v), a SARSA
/// temporal difference, and G^v_i = grad_v Q(s_i, a_i; v).
#[derive(Clone, Debug)]
pub struct ReplayingQac {
    pub critic: Critic,
    /// the window's (state, action) rows
    inputs: Vec<f64>,
}

impl ReplayingQac {
    /// `critic` takes a state and an action, concatenated; it is its own target (tau = 1).
    pub fn new(critic: Mlp, gamma: f64, beta_v: f64) -> Self {
        ReplayingQac {
            critic: Critic::new(critic, gamma, beta_v),
            inputs: Vec::new(),
        }
    }
}

impl Estimator for ReplayingQac {
    fn critic_shape(obs_dim: usize, act_dim: usize, s: &Settings) -> Option<(usize, usize)> {
        Some((obs_dim + act_dim, s.count("critic_hidden")))
    }
    fn build(critic: Option<Mlp>, s: &Settings) -> Result<Self> {
        let critic = critic.expect("a critic of critic_shape");
        Ok(ReplayingQac {
            critic: Critic::of(critic, s)?,
            inputs: Vec::new(),
        })
    }
    fn critic(&self) -> Option<&Critic> {
        Some(&self.critic)
    }
    fn critic_mut(&mut self) -> Option<&mut Critic> {
        Some(&mut self.critic)
    }

    fn chi(&self) -> usize {
        1
    }

    fn terms(&mut self, simd: Simd, w: &Window, z: &mut Vec<f64>) {
        // Q over (s_{i+j}, a_{i+j}) for j = 0..len, and j = len where a_{i+len} is known.
        let acted = w.len + w.next_action as usize;
        self.inputs.clear();
        for j in 0..acted {
            self.inputs
                .extend_from_slice(&w.states[j * w.obs_dim..(j + 1) * w.obs_dim]);
            self.inputs
                .extend_from_slice(&w.actions[j * w.act_dim..(j + 1) * w.act_dim]);
        }
        let gamma = self.critic.gamma;
        let (q_i, q_after) = self.critic.values(simd, &self.inputs);
        z.clear();
        for k in 0..w.len {
            let q_k = if k == 0 { q_i } else { q_after[k - 1] };
            // without a next action the last tuple ends the trial: Q(terminal) = 0
            let q_next = if k + 1 < acted { q_after[k] } else { 0.0 };
            z.push(w.rewards[k] + gamma * q_next - q_k);
        }
    }

    fn actor_correction(&mut self, simd: Simd, w: &Window, mu: &[f64]) -> f64 {
        // The critic's sum of differences is G^lambda_i - Q(s_i, a_i): a baseline that depends on
        // the action, which would cancel the actor's signal as Q improves. The actor's sum uses
        // Q(s_i, mu(s_i)) instead, a baseline of the state alone.
        let mut input = w.states[..w.obs_dim].to_vec();
        input.extend_from_slice(mu);
        let mut f = Forward::default();
        self.critic.net.forward(simd, &input, &mut f);
        self.critic.fwd.y[0] - f.y[0]
    }

    fn adjust(&mut self, simd: Simd, _w: &Window, sum: f64, step: f64) {
        // v := v + beta_v grad_v Q(s_i, a_i; v) SUM
        let n_in = self.critic.net.n_in;
        self.critic.step(simd, &self.inputs[..n_in], sum, step);
    }
}

/// A replaying learner (Algorithm 2 with `E`'s estimator): the actor, the engine with its
/// database, and the estimator; it learns in `learn`, nu(t) replays per step by default.
#[derive(Clone, Debug)]
pub struct Replaying<E: Estimator> {
    actor: GaussianActor,
    engine: Box<ReplayEngine>,
    estimator: E,
    settings: ReplaySettings,
    c0: usize,
    c1: f64,
    /// n: the replays done over the whole run (the step sizes' schedule reads it)
    replays: u64,
}

impl<E: Estimator> Replaying<E> {
    /// The actor (initialised first), the estimator's critic, and a database of
    /// `database_size` tuples; sizes that cannot be allocated are refused first.
    pub fn build(b: &mut Build) -> Result<Box<dyn Learner>> {
        Ok(Box::new(Self::new(b)?))
    }

    fn new(b: &mut Build) -> Result<Self> {
        let s = b.settings;
        let shape = E::critic_shape(b.obs_dim, b.act_dim, s);
        let (inputs, hidden) = shape.unwrap_or((0, 0));
        check_network_sizes(b, inputs, hidden)?;
        let n = s.count("database_size");
        let bytes = n as f64 * (2 * b.obs_dim + b.act_dim + 3) as f64 * 8.0;
        if bytes > 64e9 {
            return Err(Error::Setting(format!(
                "database_size {n} would take {:.0} GB for these state sizes; lower it",
                bytes / 1e9
            )));
        }
        let actor = GaussianActor::build(b)?;
        let critic = shape
            .map(|(inputs, hidden)| Mlp::new(inputs, hidden, 1, b.init))
            .transpose()?;
        Ok(Replaying {
            actor,
            engine: Box::new(ReplayEngine::new(Database::new(n, b.obs_dim, b.act_dim)?)),
            estimator: E::build(critic, s)?,
            settings: ReplaySettings::of(s),
            c0: s.count("c0"),
            c1: s.value("c1"),
            replays: 0,
        })
    }
}

impl<E: Estimator> Learner for Replaying<E> {
    fn mean_action(&mut self, simd: Simd, state: &[f64]) -> &[f64] {
        self.actor.mean_action(simd, state)
    }
    fn sample(&mut self, _state: &[f64], mean: &[f64], rng: &mut Rng, action: &mut [f64]) -> f64 {
        self.actor.policy.sample(mean, rng, action)
    }
    /// Alg. 2, steps 2-3: the tuple goes into the database; the target critic follows the
    /// critic, once per control step.
    fn observe(&mut self, _simd: Simd, t: &Transition) {
        let db = &mut self.engine.db;
        db.push(t.state, t.action, t.logp, t.reward, t.next_state, t.end);
        if let Some(critic) = self.estimator.critic_mut() {
            critic.target.follow(&critic.net);
        }
    }
    fn cut_trial(&mut self) {
        self.engine.db.cut_newest();
    }
    fn replays_due(&self, steps: u64) -> u64 {
        replays_per_step(self.c0, self.c1, steps)
    }
    /// Alg. 2, step 4: `n` replays, stopping early at `deadline`.
    fn learn(
        &mut self,
        simd: Simd,
        n: u64,
        deadline: Option<Instant>,
        rng: &mut Rng,
        stats: &mut ReplayStats,
    ) -> Result<()> {
        if self.engine.db.is_empty() {
            return Ok(());
        }
        let (actor, policy) = (&mut self.actor.mlp, &self.actor.policy);
        for _ in 0..n {
            if deadline.is_some_and(|d| Instant::now() >= d) {
                break;
            }
            let (e, s) = (&mut self.estimator, &self.settings);
            self.engine
                .replay_once(simd, actor, policy, e, s, self.replays, rng, stats);
            self.replays += 1;
        }
        Ok(())
    }
    fn gaussian_actor(&self) -> Option<(&Mlp, &Gaussian)> {
        Some((&self.actor.mlp, &self.actor.policy))
    }
    fn value(&self, simd: Simd, state: &[f64]) -> Option<f64> {
        let critic = &self.estimator.critic()?.net;
        if !self.estimator.critic_of_state() {
            return None;
        }
        let mut f = Forward::default();
        critic.forward(simd, state, &mut f);
        Some(f.y[0])
    }
    fn critic(&self) -> Option<&Mlp> {
        self.estimator.critic().map(|c| &c.net)
    }
    fn n_parameters(&self) -> usize {
        self.actor.mlp.params.len() + self.critic().map_or(0, |c| c.params.len())
    }
    fn is_finite(&self, simd: Simd) -> bool {
        let target = self.estimator.critic().and_then(|c| c.target.net.as_ref());
        self.actor.mlp.is_finite(simd)
            && self.critic().is_none_or(|c| c.is_finite(simd))
            && target.is_none_or(|t| t.is_finite(simd))
    }
    fn database_len(&self) -> usize {
        self.engine.db.len()
    }
    fn write(&self, w: &mut Writer) {
        self.actor.write(w);
        self.engine.db.write(w);
        if let Some(critic) = self.critic() {
            w.f64s(&critic.params);
        }
        // format 3
        w.u64(self.replays);
        if let Some(target) = self.estimator.critic().and_then(|c| c.target.net.as_ref()) {
            w.f64s(&target.params);
        }
    }
    fn read(&mut self, r: &mut Reader, steps: u64) -> Result<()> {
        self.actor.read(r)?;
        self.engine.db.read_into(r)?;
        if self.engine.db.len() as u64 > steps {
            return Err(Error::Checkpoint(
                "corrupt felis checkpoint (more transitions in the database than steps)".into(),
            ));
        }
        if let Some(critic) = self.estimator.critic_mut() {
            r.f64s_into(&mut critic.net.params, "critic parameters")?;
        }
        // A format-2 run had constant steps and bootstrapped from the critic itself (no
        // step_halflife, no target_tau): no replays counted, the target the critic.
        if r.version() < 3 {
            self.replays = 0;
            if let Some(critic) = self.estimator.critic_mut() {
                critic.target.reset(&critic.net);
            }
            return Ok(());
        }
        self.replays = r.u64()?;
        let target = self.estimator.critic_mut();
        if let Some(net) = target.and_then(|c| c.target.net.as_mut()) {
            r.f64s_into(&mut net.params, "target critic parameters")?;
        }
        Ok(())
    }
    fn clone_box(&self) -> Box<dyn Learner> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index loops read best beside the formulas
mod tests {
    use super::*;

    #[test]
    fn nu_ramps_then_saturates() {
        // the paper's c0 = 30, c1 = 0.3
        let nu = |t| replays_per_step(30, 0.3, t);
        assert_eq!(nu(1), 0);
        assert_eq!(nu(4), 1);
        assert_eq!(nu(30), 9);
        assert_eq!(nu(100), 30);
        assert_eq!(nu(1_000_000), 30);
    }

    const OBS: usize = 3;
    const ACT: usize = 2;

    struct Setup {
        engine: ReplayEngine,
        actor: Mlp,
        policy: Gaussian,
        estimator: ReplayingBac,
        settings: ReplaySettings,
    }

    /// A database filled by the actor itself, trials of `trial` steps, the last one left open.
    fn setup(steps: u64, trial: u64, capacity: usize) -> Setup {
        let simd = Simd::detect();
        let mut rng = Rng::new(21, 0);
        let actor = Mlp::new(OBS, 6, ACT, &mut rng).unwrap();
        let mut critic = Mlp::new(OBS, 7, 1, &mut rng).unwrap();
        for p in critic.params.iter_mut() {
            *p += 0.5 * rng.normal(); // a critic that is not zero, so d has some shape
        }
        let policy = Gaussian { sigma: 0.5 };
        let mut db = Database::new(capacity, OBS, ACT).unwrap();
        let mut s: Vec<f64> = (0..OBS).map(|_| rng.normal()).collect();
        let mut fwd = Forward::default();
        for t in 0..steps {
            actor.forward(simd, &s, &mut fwd);
            let mut a = [0.0; ACT];
            let logp = policy.sample(&fwd.y, &mut rng, &mut a);
            let next: Vec<f64> = (0..OBS).map(|_| rng.normal()).collect();
            let end = if t % trial == trial - 1 {
                End::Terminal
            } else {
                End::Continues
            };
            db.push(&s, &a, logp, rng.normal(), &next, end);
            s = if end == End::Terminal {
                (0..OBS).map(|_| rng.normal()).collect()
            } else {
                next
            };
        }
        Setup {
            engine: ReplayEngine::new(db),
            actor,
            policy,
            estimator: ReplayingBac::new(critic, 0.97, 0.0),
            settings: paper_settings(0.95, 0.8, 1e6),
        }
    }

    /// Mean and standard error of SUM from tuple i over `n` draws of K ~ Geom(rho).
    fn monte_carlo<E: Estimator>(
        s: &mut Setup,
        estimator: &mut E,
        i: u64,
        n: usize,
        stats: &mut ReplayStats,
    ) -> (f64, f64) {
        let mut rng = Rng::new(99, i);
        let (mut mean, mut sq) = (0.0, 0.0);
        for _ in 0..n {
            let k = rng.geometric(s.settings.rho);
            let (actor, policy, settings) = (&s.actor, &s.policy, &s.settings);
            let x = s.engine.replayed_sum(
                Simd::detect(),
                actor,
                policy,
                estimator,
                settings,
                i,
                k,
                stats,
            );
            mean += x;
            sq += x * x;
        }
        mean /= n as f64;
        (
            mean,
            ((sq / n as f64 - mean * mean).max(0.0) / n as f64).sqrt(),
        )
    }

    fn td(s: &mut Setup, t: u64) -> f64 {
        let v = |x: &[f64]| {
            let mut f = Forward::default();
            s.estimator.critic.net.forward(Simd::detect(), x, &mut f);
            f.y[0]
        };
        let db = &s.engine.db;
        let v_next = if db.end(t) == End::Terminal {
            0.0
        } else {
            v(db.next_state(t))
        };
        db.reward(t) + s.estimator.critic.gamma * v_next - v(db.state(t))
    }

    #[test]
    fn expected_sum_equals_the_sequential_discounted_sum() {
        // With the policy unchanged since the data was drawn and b large, E_K SUM =
        // sum_{k=0..L} (alpha rho)^k d_{i+k}, L where the trial (or the data) ends.
        let mut s = setup(40, 12, 100);
        for &i in &[0u64, 5, 30, 39] {
            let len = s.engine.db.terms_from(i, u64::MAX);
            let ar = s.settings.alpha * s.settings.rho;
            let exact: f64 = (0..len)
                .map(|k| ar.powi(k as i32) * td(&mut s, i + k as u64))
                .sum();
            let mut stats = ReplayStats::default();
            let mut est = s.estimator.clone();
            let (mean, se) = monte_carlo(&mut s, &mut est, i, 200_000, &mut stats);
            assert!(
                (mean - exact).abs() < 4.0 * se + 1e-9 * (1.0 + exact.abs()),
                "i={i}: Monte Carlo {mean} vs exact {exact} (se {se})"
            );
            assert_eq!(stats.capped, 0, "ratios are 1 for an unchanged policy");
        }
    }

    #[test]
    fn products_are_capped_cumulatively_at_b() {
        let mut s = setup(30, 100, 100);
        let simd = Simd::detect();
        // Move the policy away from the behaviour one, so that ratios differ from 1.
        let mut rng = Rng::new(5, 5);
        for p in s.actor.params.iter_mut() {
            *p += 0.03 * rng.normal();
        }
        s.settings.b = 1.05;
        let k = 12u64;
        let mut exercised = 0;
        for i in 0..17u64 {
            let mut stats = ReplayStats::default();
            let got = s.engine.replayed_sum(
                simd,
                &s.actor,
                &s.policy,
                &mut s.estimator,
                &s.settings,
                i,
                k,
                &mut stats,
            );
            // The same sum by hand: the running product of the factors, then the cap.
            let mut product = 1.0;
            let mut want = 0.0;
            let mut capped = 0;
            for j in 0..=k {
                let t = i + j;
                let mut f = Forward::default();
                s.actor.forward(simd, s.engine.db.state(t), &mut f);
                let ratio = (s.policy.log_density(s.engine.db.action(t), &f.y)
                    - s.engine.db.behaviour_logp(t))
                .exp();
                product *= ratio;
                capped += (product > s.settings.b) as u64;
                want += s.settings.alpha.powi(j as i32) * td(&mut s, t) * product.min(s.settings.b);
            }
            assert_eq!(stats.capped, capped, "i={i}");
            assert!(
                (got - want).abs() < 1e-9 * (1.0 + want.abs()),
                "i={i}: {got} vs {want}"
            );
            exercised += (capped > 0 && capped < k + 1) as u32;
        }
        assert!(
            exercised > 0,
            "no case exercised the cap: change the perturbation"
        );
    }

    /// A state-action critic over the same database, and its SARSA difference at t.
    fn qac(s: &Setup) -> ReplayingQac {
        let mut rng = Rng::new(23, 0);
        let mut critic = Mlp::new(OBS + ACT, 7, 1, &mut rng).unwrap();
        for p in critic.params.iter_mut() {
            *p += 0.5 * rng.normal();
        }
        ReplayingQac::new(critic, s.estimator.critic.gamma, 0.0)
    }

    fn sarsa_td(s: &Setup, q: &ReplayingQac, t: u64) -> f64 {
        let value = |x: &[f64], a: &[f64]| {
            let mut f = Forward::default();
            q.critic
                .net
                .forward(Simd::detect(), &[x, a].concat(), &mut f);
            f.y[0]
        };
        let db = &s.engine.db;
        let q_next = if db.end(t) == End::Terminal {
            0.0
        } else {
            value(db.state(t + 1), db.action(t + 1))
        };
        db.reward(t) + q.critic.gamma * q_next - value(db.state(t), db.action(t))
    }

    #[test]
    fn chi_one_expected_sum_and_products_to_k_plus_one() {
        let mut s = setup(40, 12, 100);
        let mut q = qac(&s);
        let simd = Simd::detect();
        // Unchanged policy: E_K SUM = sum_{k<L} (alpha rho)^k z_k, L by the chi = 1 rule.
        for &i in &[0u64, 5, 11, 30, 38, 39] {
            let len = s.engine.db.terms_with_next_action_from(i, u64::MAX);
            let ar = s.settings.alpha * s.settings.rho;
            let exact: f64 = (0..len)
                .map(|k| ar.powi(k as i32) * sarsa_td(&s, &q, i + k as u64))
                .sum();
            let mut stats = ReplayStats::default();
            let (mean, se) = monte_carlo(&mut s, &mut q, i, 100_000, &mut stats);
            assert!(
                (mean - exact).abs() < 4.0 * se + 1e-9 * (1.0 + exact.abs()),
                "i={i}"
            );
        }
        // A changed policy: term k weighs z_k by the product of ratios up to k + 1.
        let mut rng = Rng::new(5, 6);
        for p in s.actor.params.iter_mut() {
            *p += 0.03 * rng.normal();
        }
        s.settings.b = 1e6;
        let (i, k) = (2u64, 6u64);
        let mut stats = ReplayStats::default();
        let got = s.engine.replayed_sum(
            simd,
            &s.actor,
            &s.policy,
            &mut q,
            &s.settings,
            i,
            k,
            &mut stats,
        );
        let ratio = |t: u64| {
            let mut f = Forward::default();
            s.actor.forward(simd, s.engine.db.state(t), &mut f);
            (s.policy.log_density(s.engine.db.action(t), &f.y[..ACT])
                - s.engine.db.behaviour_logp(t))
            .exp()
        };
        let want: f64 = (0..=k)
            .map(|j| {
                let product: f64 = (0..=j + 1).map(|m| ratio(i + m)).product();
                s.settings.alpha.powi(j as i32) * sarsa_td(&s, &q, i + j) * product
            })
            .sum();
        assert!(
            (got - want).abs() < 1e-9 * (1.0 + want.abs()),
            "{got} vs {want}"
        );
    }

    /// The engine's settings (alpha, rho, b) with the actor's step 0 and every setting of ours off.
    fn paper_settings(alpha: f64, rho: f64, b: f64) -> ReplaySettings {
        ReplaySettings {
            alpha,
            rho,
            b,
            beta_theta: 0.0,
            step_halflife: 0.0,
            step_decay_start: 0.0,
            actor_share: 1.0,
            weight_decay: 0.0,
            weight_decay_start: 0.0,
            mean_penalty: 0.0,
            mean_bound: 30.0,
        }
    }

    /// A database whose density ratios are known: the actor's output layer is zero, so
    /// mu(s) = 0 and each tuple's behaviour log-density is set to give ratio e^{ln_ratio[t]}.
    /// Trials: a terminal tuple at 3, a truncated one at 6, the newest (11) inside a trial.
    fn known_ratios() -> (ReplayEngine, Mlp, Gaussian, ReplaySettings) {
        let ln_ratio = [0.5, 0.5, -0.2, 0.1, 0.7, 0.7, 0.7, 0.0, 0.3, 0.2, 0.1, 0.1];
        let mut rng = Rng::new(3, 0);
        let actor = Mlp::new(OBS, 4, ACT, &mut rng).unwrap();
        let policy = Gaussian { sigma: 0.7 };
        let mut db = Database::new(100, OBS, ACT).unwrap();
        for (t, ln_r) in ln_ratio.iter().enumerate() {
            let s: Vec<f64> = (0..OBS).map(|_| rng.normal()).collect();
            let a: Vec<f64> = (0..ACT).map(|_| rng.normal()).collect();
            let end = match t {
                3 => End::Terminal,
                6 => End::Truncated,
                _ => End::Continues,
            };
            let logp = policy.log_density(&a, &[0.0; ACT]) - ln_r;
            db.push(&s, &a, logp, 1.0, &s, end);
        }
        let settings = paper_settings(0.9, 0.5, 0.95f64.exp()); // products above e^0.95 are capped
        (ReplayEngine::new(db), actor, policy, settings)
    }

    /// Replays (i, K) one by one; each case's expected statistics are added to `want`.
    fn replay_cases<E: Estimator>(estimator: &mut E, cases: &[(u64, u64, ReplayStats)]) {
        let (mut engine, actor, policy, settings) = known_ratios();
        let (mut got, mut want) = (ReplayStats::default(), ReplayStats::default());
        for &(i, k, ref case) in cases {
            let mut one = ReplayStats::default();
            let simd = Simd::detect();
            engine.replayed_sum(simd, &actor, &policy, estimator, &settings, i, k, &mut one);
            let close = (one.ln_product_last - case.ln_product_last).abs() < 1e-12;
            let one_exact = ReplayStats {
                ln_product_last: case.ln_product_last,
                abs_z: case.abs_z,
                ..one
            };
            assert!(close, "i={i} K={k}: ln product {}", one.ln_product_last);
            assert_eq!(one_exact, *case, "i={i} K={k}");
            for (g, w) in [(&mut got, &one), (&mut want, case)] {
                g.replays += w.replays;
                g.capped_replays += w.capped_replays;
                g.first_capped_k += w.first_capped_k;
                g.age += w.age;
                g.stopped_at_trial_end += w.stopped_at_trial_end;
                g.stopped_at_newest += w.stopped_at_newest;
            }
        }
        // Totals add up over a learn call's replays.
        assert_eq!(
            (
                got.replays,
                got.age,
                got.stopped_at_trial_end,
                got.stopped_at_newest
            ),
            (
                want.replays,
                want.age,
                want.stopped_at_trial_end,
                want.stopped_at_newest
            )
        );
    }

    /// The statistics of one replay from tuple `i` (newest 11) with `k` drawn.
    #[allow(clippy::too_many_arguments)]
    fn one(
        i: u64,
        k: u64,
        terms: u64,
        capped: u64,
        first_capped: Option<u64>,
        ln_last: f64,
        stopped: Option<End>,
    ) -> (u64, u64, ReplayStats) {
        let stats = ReplayStats {
            replays: 1,
            k_drawn: k,
            terms,
            capped,
            abs_z: 0.0,
            ln_product_last: ln_last,
            capped_replays: first_capped.is_some() as u64,
            first_capped_k: first_capped.unwrap_or(0),
            age: 11 - i,
            stopped_at_trial_end: matches!(stopped, Some(End::Terminal | End::Truncated)) as u64,
            stopped_at_newest: (stopped == Some(End::Continues)) as u64,
        };
        (i, k, stats)
    }

    #[test]
    fn statistics_count_products_caps_ages_and_early_stops() {
        // chi = 0: term k weighs by the product of the ratios of i..=i+k.
        let mut rng = Rng::new(4, 0);
        let mut bac = ReplayingBac::new(Mlp::new(OBS, 3, 1, &mut rng).unwrap(), 0.9, 0.0);
        replay_cases(
            &mut bac,
            &[
                // 0..=3 then the terminal tuple: products e^{0.5, 1.0, 0.8, 0.9}
                one(0, 5, 4, 1, Some(1), 0.9, Some(End::Terminal)),
                // 4..=6 then the truncated tuple: e^{0.7, 1.4, 2.1}
                one(4, 10, 3, 2, Some(1), 2.1, Some(End::Truncated)),
                // the whole K = 1: e^{0.0, 0.3}
                one(7, 1, 2, 0, None, 0.3, None),
                // 9..=11, the newest: e^{0.2, 0.3, 0.4}
                one(9, 8, 3, 0, None, 0.4, Some(End::Continues)),
                one(11, 0, 1, 0, None, 0.1, None),
            ],
        );
        // chi = 1: term k weighs by the product up to i+k+1; a truncated tuple and the newest
        // have no next action and end the sum before them.
        let mut qac = ReplayingQac::new(Mlp::new(OBS + ACT, 3, 1, &mut rng).unwrap(), 0.9, 0.0);
        replay_cases(
            &mut qac,
            &[
                // 0..=3, terminal: weights e^{1.0, 0.8, 0.9, 0.9} (no next action after 3)
                one(0, 5, 4, 1, Some(0), 0.9, Some(End::Terminal)),
                // 4, 5, then 6 is cut: e^{1.4, 2.1}
                one(4, 10, 2, 2, Some(0), 2.1, Some(End::Truncated)),
                one(6, 0, 0, 0, None, 0.0, Some(End::Truncated)),
                // 7, 8 with a_9 known: e^{0.3, 0.5}
                one(7, 1, 2, 0, None, 0.5, None),
                // 9, 10; 11 is the newest: e^{0.3, 0.4}
                one(9, 8, 2, 0, None, 0.4, Some(End::Continues)),
                one(11, 0, 0, 0, None, 0.0, Some(End::Continues)),
            ],
        );
    }

    /// A replaying learner of `algorithm` with small networks, its settings changed as
    /// `changes` say, large steps (so that one replay's change is well above rounding), and 40
    /// transitions of a made-up task in its database.
    fn filled<E: Estimator>(algorithm: &str, changes: &[(&str, f64)]) -> Replaying<E> {
        let mut s = Settings::paper(crate::algorithms::Algorithm::parse(algorithm).unwrap());
        let sizes = [
            ("actor_hidden", 5.0),
            ("critic_hidden", 6.0),
            ("sigma", 0.5),
        ];
        let steps = [("beta_theta", 1e-2), ("beta_v", 1e-2)];
        for &(key, value) in sizes.iter().chain(&steps).chain(changes) {
            if s.get(key).is_some() {
                s.set(key, value).unwrap();
            }
        }
        let mut init = Rng::new(8, 0);
        let mut learner = Replaying::<E>::new(&mut Build {
            obs_dim: OBS,
            act_dim: ACT,
            settings: &s,
            init: &mut init,
            stored_bytes: None,
        })
        .unwrap();
        let mut rng = Rng::new(8, 1);
        let mut state: Vec<f64> = (0..OBS).map(|_| rng.normal()).collect();
        for t in 0..40 {
            let mean = learner.mean_action(Simd::detect(), &state).to_vec();
            let mut action = [0.0; ACT];
            let logp = learner.sample(&state, &mean, &mut rng, &mut action);
            let next: Vec<f64> = (0..OBS).map(|_| rng.normal()).collect();
            let end = if t % 13 == 12 {
                End::Terminal
            } else {
                End::Continues
            };
            learner.observe(
                Simd::detect(),
                &Transition {
                    state: &state,
                    action: &action,
                    logp,
                    reward: rng.normal(),
                    next_state: &next,
                    end,
                },
            );
            state = next;
        }
        learner
    }

    /// The learned parameters, actor then critic.
    fn parameters<E: Estimator>(l: &Replaying<E>) -> Vec<f64> {
        let critic = l.estimator.critic().map_or(&[][..], |c| &c.net.params[..]);
        [&l.actor.mlp.params[..], critic].concat()
    }

    /// What one replay from `l` (with the replay stream `rng`) changes in each parameter.
    fn one_replay_change<E: Estimator>(l: &Replaying<E>, rng: &Rng) -> Vec<f64> {
        let mut after = l.clone();
        after
            .learn(
                Simd::detect(),
                1,
                None,
                &mut rng.clone(),
                &mut ReplayStats::default(),
            )
            .unwrap();
        let (p, q) = (parameters(l), parameters(&after));
        q.iter().zip(&p).map(|(q, p)| q - p).collect()
    }

    #[test]
    fn the_step_factor_is_harmonic_in_the_replays_and_1_without_a_halflife() {
        let mut s = known_ratios().3;
        assert_eq!(s.step_factor(0), 1.0);
        assert_eq!(s.step_factor(u64::MAX), 1.0);
        s.step_halflife = 100.0;
        let factors: Vec<f64> = [0, 100, 300, 900].map(|n| s.step_factor(n)).into();
        assert_eq!(factors, [1.0, 0.5, 0.25, 0.1]);
        // With n0 the first n0 replays keep the constant step; the decrease is then shifted.
        s.step_decay_start = 1000.0;
        let factors: Vec<f64> = [0, 999, 1000, 1100, 1300].map(|n| s.step_factor(n)).into();
        assert_eq!(factors, [1.0, 1.0, 1.0, 0.5, 0.25]);
    }

    fn steps_shrink_as_h_over_h_plus_n<E: Estimator>(algorithm: &str) {
        // The same learner, the same draws, after n replays: with H the replay's change of
        // every parameter is H / (H + n) times the constant-step one.
        let (h, n) = (250.0, 750u64);
        let mut warm = filled::<E>(algorithm, &[]);
        let mut rng = Rng::new(3, 3);
        warm.learn(
            Simd::detect(),
            20,
            None,
            &mut rng,
            &mut ReplayStats::default(),
        )
        .unwrap(); // a critic that is not 0
        let constant = one_replay_change(&warm, &rng);
        let mut decaying = warm.clone();
        decaying.settings.step_halflife = h;
        decaying.replays = n;
        let decayed = one_replay_change(&decaying, &rng);
        let moved = constant.iter().filter(|d| d.abs() > 1e-9).count();
        assert!(
            moved > constant.len() / 4,
            "{algorithm}: {moved} parameters moved"
        );
        for (j, (c, d)) in constant.iter().zip(&decayed).enumerate() {
            let want = c * h / (h + n as f64);
            assert!(
                (d - want).abs() <= 1e-9 * c.abs() + 1e-15,
                "{algorithm} parameter {j}: {d} vs {want} ({c} at constant steps)"
            );
        }
        // At n = 0 the first step is the constant one, bit for bit.
        decaying.replays = 0;
        assert_eq!(one_replay_change(&decaying, &rng), constant, "{algorithm}");
    }

    #[test]
    fn steps_shrink_as_h_over_h_plus_n_for_every_replaying_learner() {
        steps_shrink_as_h_over_h_plus_n::<ReplayingBac>("replaying-bac");
        steps_shrink_as_h_over_h_plus_n::<ReplayingQac>("replaying-qac");
        steps_shrink_as_h_over_h_plus_n::<Olpomdp>("olpomdp");
    }

    #[test]
    fn the_replays_done_count_every_replay_and_travel_in_the_record() {
        let mut l = filled::<ReplayingBac>("replaying-bac", &[("step_halflife", 30.0)]);
        let mut rng = Rng::new(4, 4);
        l.learn(
            Simd::detect(),
            7,
            None,
            &mut rng,
            &mut ReplayStats::default(),
        )
        .unwrap();
        l.learn(
            Simd::detect(),
            5,
            None,
            &mut rng,
            &mut ReplayStats::default(),
        )
        .unwrap();
        assert_eq!(l.replays, 12);
        let mut w = Writer::new();
        l.write(&mut w);
        let bytes = w.finish().unwrap();
        let mut back = filled::<ReplayingBac>("replaying-bac", &[("step_halflife", 30.0)]);
        back.read(&mut Reader::open(&bytes).unwrap(), 40).unwrap();
        assert_eq!(back.replays, 12);
        assert_eq!(parameters(&back), parameters(&l));
    }

    #[test]
    fn the_target_follows_the_polyak_formula_and_is_the_critic_at_tau_1() {
        let mut rng = Rng::new(1, 0);
        let mut critic = Mlp::new(2, 3, 1, &mut rng).unwrap();
        assert!(Target::of(&critic, 1.0).unwrap().net.is_none());
        let mut target = Target::of(&critic, 0.25).unwrap();
        let copy = target.net.as_ref().unwrap();
        assert_eq!((&copy.params[..], copy.n_hidden), (&critic.params[..], 3));
        // Values exact in binary: target 1, critic 5, tau 1/4.
        critic.params.fill(5.0);
        target.net.as_mut().unwrap().params.fill(1.0);
        for want in [2.0, 2.75, 3.3125] {
            target.follow(&critic);
            let net = target.net.as_ref().unwrap();
            assert!(net.params.iter().all(|&p| p == want), "{want}");
        }
        target.reset(&critic);
        assert_eq!(&target.net.unwrap().params[..], &critic.params[..]);
    }

    /// SUM from tuple i with K = k by hand, the critic `v` at s_i and the target `vt` at the
    /// states after it (Replaying BAC, b large).
    fn sum_by_hand(s: &Setup, v: &Mlp, vt: &Mlp, i: u64, k: u64) -> f64 {
        let simd = Simd::detect();
        let value = |net: &Mlp, x: &[f64]| {
            let mut f = Forward::default();
            net.forward(simd, x, &mut f);
            f.y[0]
        };
        let db = &s.engine.db;
        let (mut product, mut sum) = (1.0, 0.0);
        for j in 0..db.terms_from(i, k) as u64 {
            let t = i + j;
            let mut f = Forward::default();
            s.actor.forward(simd, db.state(t), &mut f);
            product *= (s.policy.log_density(db.action(t), &f.y) - db.behaviour_logp(t)).exp();
            let v_next = match db.end(t) {
                End::Terminal => 0.0,
                _ => value(vt, db.next_state(t)),
            };
            let v_t = value(if j == 0 { v } else { vt }, db.state(t));
            let d = db.reward(t) + s.estimator.critic.gamma * v_next - v_t;
            sum += s.settings.alpha.powi(j as i32) * d * product;
        }
        sum
    }

    #[test]
    fn sums_bootstrap_from_the_target_and_correct_the_critics_own_value() {
        let mut s = setup(40, 12, 100);
        let simd = Simd::detect();
        let critic = s.estimator.critic.net.clone();
        let mut moved = s.estimator.clone();
        moved.critic.target = Target::of(&critic, 0.5).unwrap();
        let mut rng = Rng::new(6, 6);
        let target = moved.critic.target.net.as_mut().unwrap();
        for p in target.params.iter_mut() {
            *p += 0.3 * rng.normal();
        }
        let target = target.clone();
        for &(i, k) in &[(0u64, 0u64), (3, 5), (8, 20), (26, 9), (39, 3)] {
            let mut sum = |e: &mut ReplayingBac| {
                let mut stats = ReplayStats::default();
                let (a, p, st) = (&s.actor, &s.policy, &s.settings);
                s.engine.replayed_sum(simd, a, p, e, st, i, k, &mut stats)
            };
            let (plain, targeted) = (sum(&mut s.estimator.clone()), sum(&mut moved));
            let close = |a: f64, b: f64| (a - b).abs() < 1e-9 * (1.0 + b.abs());
            let want = sum_by_hand(&s, &critic, &target, i, k);
            assert!(close(targeted, want), "i={i} K={k}: {targeted} vs {want}");
            let want_plain = sum_by_hand(&s, &critic, &critic, i, k);
            assert!(
                close(plain, want_plain),
                "i={i} K={k}: {plain} vs {want_plain}"
            );
            assert!(
                !close(targeted, plain),
                "i={i} K={k}: the target changed nothing"
            );
        }
    }

    #[test]
    fn a_state_action_critic_bootstraps_from_its_target_too() {
        let mut s = setup(40, 12, 100);
        let simd = Simd::detect();
        let mut q = qac(&s);
        let critic = q.critic.net.clone();
        q.critic.target = Target::of(&critic, 0.5).unwrap();
        let mut rng = Rng::new(7, 7);
        let target = q.critic.target.net.as_mut().unwrap();
        for p in target.params.iter_mut() {
            *p += 0.3 * rng.normal();
        }
        let target = target.clone();
        let value = |net: &Mlp, t: u64| {
            let db = &s.engine.db;
            let mut f = Forward::default();
            net.forward(simd, &[db.state(t), db.action(t)].concat(), &mut f);
            f.y[0]
        };
        // The policy is the behaviour one and b large: the products are 1 up to rounding.
        let (i, k) = (2u64, 6u64);
        let len = s.engine.db.terms_with_next_action_from(i, k) as u64;
        let want: f64 = (0..len)
            .map(|j| {
                let t = i + j;
                let q_next = if s.engine.db.end(t) == End::Terminal {
                    0.0
                } else {
                    value(&target, t + 1)
                };
                let q_t = value(if j == 0 { &critic } else { &target }, t);
                let d = s.engine.db.reward(t) + q.critic.gamma * q_next - q_t;
                s.settings.alpha.powi(j as i32) * d
            })
            .sum();
        let mut stats = ReplayStats::default();
        let (a, p, st) = (&s.actor, &s.policy, &s.settings);
        let got = s
            .engine
            .replayed_sum(simd, a, p, &mut q, st, i, k, &mut stats);
        assert!(
            (got - want).abs() < 1e-9 * (1.0 + want.abs()),
            "{got} vs {want}"
        );
    }

    /// The target critic's parameters of a learner with one.
    fn target_of(l: &Replaying<ReplayingBac>) -> Vec<f64> {
        l.estimator
            .critic
            .target
            .net
            .as_ref()
            .unwrap()
            .params
            .to_vec()
    }

    #[test]
    fn the_target_lags_once_per_control_step_and_travels_in_the_record() {
        let tau = 0.125;
        let mut l = filled::<ReplayingBac>("replaying-bac", &[("target_tau", tau)]);
        assert!(filled::<ReplayingBac>("replaying-bac", &[])
            .estimator
            .critic
            .target
            .net
            .is_none());
        let mut rng = Rng::new(5, 5);
        let before = target_of(&l);
        l.learn(
            Simd::detect(),
            30,
            None,
            &mut rng,
            &mut ReplayStats::default(),
        )
        .unwrap();
        assert_eq!(
            target_of(&l),
            before,
            "replays move the critic, not its target"
        );
        let critic = l.estimator.critic.net.params.to_vec();
        assert_ne!(critic, before);
        let (state, next) = ([0.1, 0.2, 0.3], [0.3, 0.2, 0.1]);
        let t = Transition {
            state: &state,
            action: &[0.5, -0.5],
            logp: -1.0,
            reward: 1.0,
            next_state: &next,
            end: End::Continues,
        };
        l.observe(Simd::detect(), &t);
        let want: Vec<f64> = (before.iter().zip(&critic))
            .map(|(t, c)| (1.0 - tau) * t + tau * c)
            .collect();
        assert_eq!(target_of(&l), want);
        assert!(
            target_of(&l).iter().zip(&critic).any(|(t, c)| t != c),
            "it lags"
        );
        // The record holds it, and a target that is not finite is divergence.
        let mut w = Writer::new();
        l.write(&mut w);
        let bytes = w.finish().unwrap();
        let mut back = filled::<ReplayingBac>("replaying-bac", &[("target_tau", tau)]);
        back.read(&mut Reader::open(&bytes).unwrap(), 41).unwrap();
        assert_eq!(target_of(&back), target_of(&l));
        assert!(back.is_finite(Simd::detect()));
        back.estimator.critic.target.net.as_mut().unwrap().params[3] = f64::NAN;
        assert!(!back.is_finite(Simd::detect()));
    }

    #[test]
    fn the_actor_steps_on_an_even_share_of_the_replays() {
        let mut s = known_ratios().3;
        assert!((0..1000).all(|n| s.steps_actor(n)));
        s.actor_share = 0.25;
        let which: Vec<u64> = (0..12).filter(|&n| s.steps_actor(n)).collect();
        assert_eq!(which, [3, 7, 11]);
        s.actor_share = 0.3;
        assert_eq!((0..1000).filter(|&n| s.steps_actor(n)).count(), 300);
    }

    #[test]
    fn a_replay_that_skips_the_actor_still_steps_the_critic() {
        let mut l = filled::<ReplayingBac>("replaying-bac", &[("actor_replay_share", 0.5)]);
        let mut rng = Rng::new(2, 2);
        l.learn(
            Simd::detect(),
            10,
            None,
            &mut rng,
            &mut ReplayStats::default(),
        )
        .unwrap(); // a critic that is not 0
        let mut paper = l.clone();
        paper.settings.actor_share = 1.0;
        let n_actor = l.actor.mlp.params.len();
        for n in [10u64, 11] {
            // replay 10 skips the actor (floor(5.5) = floor(5)); replay 11 steps it
            l.replays = n;
            paper.replays = n;
            let (skipped, full) = (one_replay_change(&l, &rng), one_replay_change(&paper, &rng));
            let actor_moved = skipped[..n_actor].iter().any(|&d| d != 0.0);
            assert_eq!(actor_moved, n == 11, "replay {n}");
            assert!(full[..n_actor].iter().any(|&d| d != 0.0));
            assert_eq!(
                skipped[n_actor..],
                full[n_actor..],
                "the critic's step is the same"
            );
            assert!(skipped[n_actor..].iter().any(|&d| d != 0.0));
            if n == 11 {
                assert_eq!(skipped, full);
            }
        }
    }

    #[test]
    fn weight_decay_shrinks_what_a_replay_stepped_by_its_factor() {
        // After the same replay's steps, the decaying learner's parameters are the plain
        // learner's times 1 - lambda_w f: the actor's only where the replay stepped it.
        let lw = 1e-3;
        for (share, n, halflife) in [(1.0, 10u64, 0.0), (0.5, 10, 0.0), (1.0, 30, 10.0)] {
            let changes = [("actor_replay_share", share), ("step_halflife", halflife)];
            let mut plain = filled::<ReplayingBac>("replaying-bac", &changes);
            let mut rng = Rng::new(2, 2);
            plain
                .learn(
                    Simd::detect(),
                    10,
                    None,
                    &mut rng,
                    &mut ReplayStats::default(),
                )
                .unwrap();
            plain.replays = n;
            let mut decaying = plain.clone();
            decaying.settings.weight_decay = lw;
            let (before, s) = (parameters(&plain), plain.settings);
            let keep = 1.0 - lw * s.step_factor(n);
            plain
                .learn(
                    Simd::detect(),
                    1,
                    None,
                    &mut rng.clone(),
                    &mut ReplayStats::default(),
                )
                .unwrap();
            decaying
                .learn(
                    Simd::detect(),
                    1,
                    None,
                    &mut rng.clone(),
                    &mut ReplayStats::default(),
                )
                .unwrap();
            let (p, d) = (parameters(&plain), parameters(&decaying));
            let n_actor = plain.actor.mlp.params.len();
            let actor_keep = if s.steps_actor(n) { keep } else { 1.0 };
            assert_eq!(
                s.steps_actor(n),
                share == 1.0,
                "replay 10 skips the actor at 0.5"
            );
            for (j, (p, d)) in p.iter().zip(&d).enumerate() {
                let k = if j < n_actor { actor_keep } else { keep };
                assert_eq!(*d, p * k, "parameter {j} at share {share}, H {halflife}");
            }
            assert!(
                before.iter().zip(&p).any(|(b, p)| b != p),
                "the replay stepped"
            );
        }
        // With n_w, the first n_w replays are the plain learner's; the decay begins at n_w.
        let changes = [("weight_decay", lw), ("weight_decay_start", 11.0)];
        let mut late = filled::<ReplayingBac>("replaying-bac", &changes);
        let mut plain = late.clone();
        plain.settings.weight_decay = 0.0;
        let mut rng = Rng::new(3, 3);
        late.learn(
            Simd::detect(),
            10,
            None,
            &mut rng.clone(),
            &mut ReplayStats::default(),
        )
        .unwrap();
        plain
            .learn(
                Simd::detect(),
                10,
                None,
                &mut rng,
                &mut ReplayStats::default(),
            )
            .unwrap();
        assert_eq!(
            parameters(&late),
            parameters(&plain),
            "replays 0-9 undecayed"
        );
        let (s, n_actor) = (late.settings, late.actor.mlp.params.len());
        assert_eq!((s.weight_decay_at(10), s.weight_decay_at(11)), (0.0, lw));
        late.learn(
            Simd::detect(),
            1,
            None,
            &mut rng.clone(),
            &mut ReplayStats::default(),
        )
        .unwrap();
        plain
            .learn(
                Simd::detect(),
                1,
                None,
                &mut rng.clone(),
                &mut ReplayStats::default(),
            )
            .unwrap();
        assert_eq!(parameters(&late), parameters(&plain), "replay 10 undecayed");
        late.learn(
            Simd::detect(),
            1,
            None,
            &mut rng.clone(),
            &mut ReplayStats::default(),
        )
        .unwrap();
        plain
            .learn(
                Simd::detect(),
                1,
                None,
                &mut rng.clone(),
                &mut ReplayStats::default(),
            )
            .unwrap();
        let (p, d) = (parameters(&plain), parameters(&late));
        assert!(
            p.iter().zip(&d).all(|(p, d)| *d == p * (1.0 - lw)),
            "replay 11 decays"
        );
        assert!(n_actor > 0 && p.iter().any(|&p| p != 0.0));
        // Over many replays the decaying networks' norms stay smaller than the plain ones'.
        let norm = |l: &Replaying<ReplayingBac>| parameters(l).iter().map(|p| p * p).sum::<f64>();
        let plain = filled::<ReplayingBac>("replaying-bac", &[]);
        let decaying = filled::<ReplayingBac>("replaying-bac", &[("weight_decay", 1e-2)]);
        let (mut a, mut b) = (plain, decaying);
        a.learn(
            Simd::detect(),
            500,
            None,
            &mut Rng::new(4, 4),
            &mut ReplayStats::default(),
        )
        .unwrap();
        b.learn(
            Simd::detect(),
            500,
            None,
            &mut Rng::new(4, 4),
            &mut ReplayStats::default(),
        )
        .unwrap();
        assert!(
            norm(&b) < 0.9 * norm(&a),
            "{} against {}",
            norm(&b),
            norm(&a)
        );
    }

    #[test]
    fn mean_excess_is_the_step_back_to_the_bound() {
        let mut out = [9.0; 4];
        assert!(mean_excess(&[2.5, -0.5, -3.0, 1.0], 1.0, &mut out));
        assert_eq!(out, [-1.5, 0.0, 2.0, 0.0]);
        assert!(!mean_excess(&[0.9, -1.0], 1.0, &mut out[..2]));
        assert_eq!(out[..2], [0.0, 0.0]);
    }

    #[test]
    fn mean_penalty_pulls_a_mean_past_its_bound_back_and_is_idle_within_it() {
        let mut rng = Rng::new(6, 0);
        let probes: Vec<Vec<f64>> = (0..20)
            .map(|_| (0..OBS).map(|_| rng.normal()).collect())
            .collect();
        // How far the means at the probe states are past `bound`, summed.
        let excess = |l: &mut Replaying<ReplayingBac>, bound: f64| -> f64 {
            let mut total = 0.0;
            for s in &probes {
                let mu = l.mean_action(Simd::detect(), s);
                total += mu.iter().map(|m| (m.abs() - bound).max(0.0)).sum::<f64>();
            }
            total
        };
        let learned = |changes: &[(&str, f64)]| {
            let mut l = filled::<ReplayingBac>("replaying-bac", changes);
            l.learn(
                Simd::detect(),
                300,
                None,
                &mut Rng::new(3, 3),
                &mut ReplayStats::default(),
            )
            .unwrap();
            l
        };
        // Within the default bound (30) these means never leave it: not a bit changes.
        let plain = learned(&[]);
        assert!(excess(&mut plain.clone(), 30.0) == 0.0);
        let idle = learned(&[("mean_penalty", 10.0)]);
        assert_eq!(parameters(&idle), parameters(&plain));
        // With a bound below the means' size, the penalty pulls them back toward it.
        let bound = 0.05;
        let mut free = learned(&[("mean_bound", bound)]);
        let mut held = learned(&[("mean_bound", bound), ("mean_penalty", 10.0)]);
        let (past_free, past_held) = (excess(&mut free, bound), excess(&mut held, bound));
        assert!(past_free > 0.0, "the test's means start past the bound");
        assert!(
            past_held < 0.5 * past_free,
            "{past_held} against {past_free}"
        );
    }

    #[test]
    fn a_replay_never_crosses_a_trial_or_reads_past_the_newest_tuple() {
        let mut s = setup(50, 7, 20); // ring wrapped: holds 30..49
        let simd = Simd::detect();
        let mut rng = Rng::new(1, 2);
        let mut stats = ReplayStats::default();
        for _ in 0..2000 {
            let i = s.engine.db.oldest() + rng.below(s.engine.db.len() as u64);
            let k = rng.geometric(0.9);
            s.engine.replayed_sum(
                simd,
                &s.actor,
                &s.policy,
                &mut s.estimator,
                &s.settings,
                i,
                k,
                &mut stats,
            );
            let w = &s.engine.window;
            let last = i + w.len as u64 - 1;
            assert!(last <= s.engine.db.newest());
            assert!(w.len as u64 <= k + 1);
            for t in i..last {
                assert_eq!(
                    s.engine.db.end(t),
                    End::Continues,
                    "crossed the end of a trial"
                );
            }
            // stopped early only at an end or at the newest tuple
            if (w.len as u64) < k + 1 {
                assert!(s.engine.db.end(last) != End::Continues || last == s.engine.db.newest());
            }
            assert_eq!(&w.states[w.len * OBS..], s.engine.db.next_state(last));
        }
    }
}
