//! One gradient update of SAC (Alg. 1's gradient step): the soft targets, the twin critics'
//! and the actor's passes, the temperature, the targets' average and the checks of each step.
use super::*;

impl Sac {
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
    pub(super) fn soft_targets(&mut self, alpha: f32) {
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

    /// `J_Q` and its gradient for each critic into `work.q_grad` (the targets y held fixed);
    /// returns `J_Q` and the mean Q. (The tests' entry; `update` marks the two halves apart.)
    #[cfg(test)]
    pub(super) fn critic_gradients(&mut self) -> (f64, f64) {
        let loss_and_mean_q = self.critic_forward();
        self.critic_backward();
        loss_and_mean_q
    }

    /// Both critics on the minibatch, and `dJ_Q/dQ_i` into `work.dq`; returns `J_Q` and the mean Q.
    pub(super) fn critic_forward(&mut self) -> (f64, f64) {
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
    pub(super) fn critic_backward(&mut self) {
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
    pub(super) fn actor_gradients(&mut self, alpha: f32) -> (f32, f32) {
        let loss_and_mean_log_pi = self.actor_forward(alpha);
        self.actor_backward(alpha);
        loss_and_mean_log_pi
    }

    /// `a ~ pi(.|s)`, both critics on it and `dJ_pi/dQ_i` into `work.dq`; returns `J_pi` and the
    /// mean log pi.
    pub(super) fn actor_forward(&mut self, alpha: f32) -> (f32, f32) {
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
    pub(super) fn actor_backward(&mut self, alpha: f32) {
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
    pub(super) fn refused(&self, what: &str) -> Error {
        Error::Diverged(format!(
            "SAC's update {}: {what} is not finite or past f32's range (|x| > {:e}), so that step was not taken and the agent can still act, learn and be saved; lower critic_lr / actor_lr or updates_per_step, or scale the states and rewards down",
            self.updates + 1,
            input::F32.limit
        ))
    }

    pub(super) fn check_finite(&self, critic_loss: f64, actor_loss: Option<f64>) -> Result<()> {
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
}
