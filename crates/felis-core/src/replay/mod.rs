//! Actor-Critic with Experience Replay (Algorithm 2): the generic engine. An estimator of the
//! form (6) plugs in by giving the terms z_{i,k} and the adjustment of its auxiliary parameters
//! v; the engine draws i and K, computes the truncated density-ratio products and adjusts theta.
use crate::codec::{Reader, Writer};
use crate::database::{Database, End};
use crate::error::{Error, Result};
use crate::kernels::Simd;
use crate::learner::{
    check_network_sizes, ActingPolicy, Build, GaussianActor, Learner, ReplayStats, Transition,
};
use crate::network::{Forward, Mlp};
use crate::policy::Gaussian;
use crate::rng::Rng;
use crate::settings::Settings;
use std::time::Instant;

mod critic;
mod estimators;
mod window;

pub use estimators::{Estimator, Olpomdp, ReplayingBac, ReplayingQac};
pub use window::Window;

/// The engine's settings (Algorithm 2 and eq. (6)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplaySettings {
    pub alpha: f64,
    pub rho: f64,
    pub b: f64,
    pub beta_theta: f64,
    /// H: the step sizes' half-life in replays \[ours\] (0: constant)
    pub step_halflife: f64,
    /// n0: replays at the constant step before the decrease begins \[ours\] (0: from the first)
    pub step_decay_start: f64,
    /// the share of replays that also step the actor \[ours\] (1: all, the paper)
    pub actor_share: f64,
    /// lambda_w: each replay shrinks the parameters it stepped by 1 - lambda_w times its step
    /// factor \[ours\] (0: no decay, the paper)
    pub weight_decay: f64,
    /// n_w: replays before the weight decay begins \[ours\] (0: from the first)
    pub weight_decay_start: f64,
    /// kappa_mu: each actor step also steps down kappa_mu / 2 sum_d max(0, |mu_d| - mu_max)^2
    /// at the replayed state \[ours\] (0: none, the paper)
    pub mean_penalty: f64,
    /// mu_max: the bound of the policy's mean that `mean_penalty` enforces \[ours\]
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

    /// The factor H / (H + max(0, n - n0)) of both step sizes after `n` replays \[ours\]: the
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

    /// lambda_w at replay `n` (from 0) \[ours\]: 0 for the first n_w replays, which take off
    /// without the decay.
    pub fn weight_decay_at(&self, n: u64) -> f64 {
        if (n as f64) < self.weight_decay_start {
            0.0
        } else {
            self.weight_decay
        }
    }

    /// Whether replay `n` (from 0) steps the actor as well as the critic \[ours\]: evenly spread,
    /// floor(share (n + 1)) replays of the first n + 1 do; every one where share = 1.
    pub fn steps_actor(&self, n: u64) -> bool {
        let share = self.actor_share;
        share == 1.0 || (share * (n + 1) as f64).floor() > (share * n as f64).floor()
    }
}

/// `out_d = clip(mu_d, -bound, bound) - mu_d`, minus the gradient of the mean penalty's
/// `max(0, |mu_d| - bound)^2 / 2`; whether any is not zero.
pub(crate) fn mean_excess(mu: &[f64], bound: f64, out: &mut [f64]) -> bool {
    let mut any = false;
    for (o, &m) in out.iter_mut().zip(mu) {
        *o = m.clamp(-bound, bound) - m;
        any |= *o != 0.0;
    }
    any
}

/// nu(t) = min(c0, floor(c1 t)) replays after the t-th step [floor: ours]. The tiny relative
/// nudge keeps products such as 0.3 * 30 = 8.999... from rounding down a whole step.
pub(crate) fn replays_per_step(c0: usize, c1: f64, t: u64) -> u64 {
    let ramp = (c1 * t as f64 * (1.0 + 1e-12)).floor();
    ramp.min(c0 as f64) as u64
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

    /// \[ours\] A step down the penalty kappa_mu / 2 sum_d max(0, |mu_d(s_i)| - mu_max)^2 with the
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
    fn acting_policy(&self) -> Box<dyn ActingPolicy> {
        self.actor.acting_policy()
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
mod learner_tests;
#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index loops read best beside the formulas
mod tests;
