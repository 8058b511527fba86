//! The Basic Actor-Critic (Algorithm 1): sequential, with eligibility traces; it learns in
//! `observe`, once per step.
use crate::codec::{Reader, Writer};
use crate::database::End;
use crate::error::Result;
use crate::kernels::Simd;
use crate::learner::{
    check_network_sizes, ActingPolicy, Build, GaussianActor, Learner, ReplayStats, Transition,
};
use crate::memory;
use crate::network::{Forward, Mlp};
use crate::policy::Gaussian;
use crate::rng::Rng;
use crate::settings::Settings;
use std::time::Instant;

#[derive(Clone, Debug)]
pub struct BasicActorCritic {
    pub critic: Mlp,
    /// eligibility trace of the actor, y_theta
    pub y_theta: Vec<f64>,
    /// eligibility trace of the critic, y_v
    pub y_v: Vec<f64>,
    pub gamma: f64,
    pub lambda: f64,
    pub beta_theta: f64,
    pub beta_v: f64,
    actor_fwd: Forward,
    critic_fwd: Forward,
    pair: Vec<f64>,
    delta: Vec<f64>,
    g: Vec<f64>,
}

impl BasicActorCritic {
    /// Allocates the traces (and the scratch the size of a state) fallibly.
    pub fn new(critic: Mlp, n_actor_params: usize, settings: &Settings) -> Result<Self> {
        let n_critic = critic.params.len();
        let mut pair = Vec::new();
        memory::reserve(&mut pair, 2 * critic.n_in, "two states")?;
        Ok(BasicActorCritic {
            y_theta: memory::filled(n_actor_params, 0.0, "the actor's eligibility trace")?,
            y_v: memory::filled(n_critic, 0.0, "the critic's eligibility trace")?,
            critic,
            gamma: settings.value("gamma"),
            lambda: settings.value("lambda"),
            beta_theta: settings.value("beta_theta"),
            beta_v: settings.value("beta_v"),
            actor_fwd: Forward::default(),
            critic_fwd: Forward::default(),
            pair,
            delta: Vec::new(),
            g: Vec::new(),
        })
    }

    /// Steps 3-10 of Algorithm 1 for the transition (s_t, a_t, r_t, s_{t+1}); returns d_t.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        simd: Simd,
        actor: &mut Mlp,
        policy: &Gaussian,
        state: &[f64],
        action: &[f64],
        reward: f64,
        next_state: &[f64],
        end: End,
    ) -> f64 {
        // Steps 3-4: d_t = r_t + gamma V(s_{t+1}; v) - V(s_t; v), with V(terminal) = 0.
        self.pair.clear();
        self.pair.extend_from_slice(state);
        self.pair.extend_from_slice(next_state);
        self.critic.forward(simd, &self.pair, &mut self.critic_fwd);
        let v_next = if end == End::Terminal {
            0.0
        } else {
            self.critic_fwd.y[1]
        };
        let d = reward + self.gamma * v_next - self.critic_fwd.y[0];
        let decay = self.gamma * self.lambda;

        // Steps 6-7: y_theta := gamma lambda y_theta + beta_theta grad_theta ln pi(a_t; s_t, theta),
        // then theta := theta + y_theta d_t (one pass over both).
        actor.forward(simd, state, &mut self.actor_fwd);
        self.delta.resize(actor.n_out, 0.0);
        policy.score_wrt_mean(action, &self.actor_fwd.y[..actor.n_out], &mut self.delta);
        actor.trace_step(
            simd,
            state,
            &self.actor_fwd,
            0,
            &self.delta,
            &mut self.y_theta,
            (decay, self.beta_theta, d),
            &mut self.g,
        );
        // Steps 9-10: y_v := gamma lambda y_v + beta_v grad_v V(s_t; v), then v := v + y_v d_t.
        self.critic.trace_step(
            simd,
            state,
            &self.critic_fwd,
            0,
            &[1.0],
            &mut self.y_v,
            (decay, self.beta_v, d),
            &mut self.g,
        );

        // [ours] traces restart with each trial: the paper's algorithm is written for one
        // continuing task.
        if end != End::Continues {
            self.restart_traces();
        }
        d
    }

    /// Zeroes the eligibility traces: a new trial starts.
    pub fn restart_traces(&mut self) {
        self.y_theta.fill(0.0);
        self.y_v.fill(0.0);
    }
}

/// The sequential BAC as the agent's learner: the actor and Algorithm 1's critic and traces.
#[derive(Clone, Debug)]
pub struct Bac {
    actor: GaussianActor,
    bac: BasicActorCritic,
    /// d_t of the last update, for the divergence check (not checkpointed: a diverged agent
    /// is never saved)
    last_d: f64,
}

impl Bac {
    /// The actor (initialised first), then the critic V(s; v) of `critic_hidden` units.
    pub fn build(b: &mut Build) -> Result<Box<dyn Learner>> {
        let critic_hidden = b.settings.count("critic_hidden");
        check_network_sizes(b, b.obs_dim, critic_hidden)?;
        let actor = GaussianActor::build(b)?;
        let critic = Mlp::new(b.obs_dim, critic_hidden, 1, b.init)?;
        let bac = BasicActorCritic::new(critic, actor.mlp.params.len(), b.settings)?;
        Ok(Box::new(Bac {
            actor,
            bac,
            last_d: 0.0,
        }))
    }
}

impl Learner for Bac {
    fn mean_action(&mut self, simd: Simd, state: &[f64]) -> &[f64] {
        self.actor.mean_action(simd, state)
    }
    fn sample(&mut self, _state: &[f64], mean: &[f64], rng: &mut Rng, action: &mut [f64]) -> f64 {
        self.actor.policy.sample(mean, rng, action)
    }
    fn acting_policy(&self) -> Box<dyn ActingPolicy> {
        self.actor.acting_policy()
    }
    fn observe(&mut self, simd: Simd, t: &Transition) {
        let actor = &mut self.actor;
        let (state, action) = (t.state, t.action);
        let (reward, next) = (t.reward, t.next_state);
        self.last_d = self.bac.update(
            simd,
            &mut actor.mlp,
            &actor.policy,
            state,
            action,
            reward,
            next,
            t.end,
        );
    }
    fn cut_trial(&mut self) {
        self.bac.restart_traces();
    }
    fn replays_due(&self, _steps: u64) -> u64 {
        0
    }
    fn learn(
        &mut self,
        _: Simd,
        _: u64,
        _: Option<Instant>,
        _: &mut Rng,
        _: &mut ReplayStats,
    ) -> Result<()> {
        Ok(())
    }
    fn gaussian_actor(&self) -> Option<(&Mlp, &Gaussian)> {
        Some((&self.actor.mlp, &self.actor.policy))
    }
    fn value(&self, simd: Simd, state: &[f64]) -> Option<f64> {
        let mut f = Forward::default();
        self.bac.critic.forward(simd, state, &mut f);
        Some(f.y[0])
    }
    fn critic(&self) -> Option<&Mlp> {
        Some(&self.bac.critic)
    }
    fn n_parameters(&self) -> usize {
        self.actor.mlp.params.len() + self.bac.critic.params.len()
    }
    /// The parameters, and the discounted sum d_t / (1 - gamma) of a TD error this large: the
    /// scale of the values the critic must learn (the replayed SUM of the replaying learners).
    fn is_finite(&self, simd: Simd) -> bool {
        let horizon = 1.0 / (1.0 - self.bac.gamma);
        (self.last_d * horizon).is_finite()
            && self.actor.mlp.is_finite(simd)
            && self.bac.critic.is_finite(simd)
    }
    fn database_len(&self) -> usize {
        0
    }
    fn write(&self, w: &mut Writer) {
        self.actor.write(w);
        w.f64s(&self.bac.critic.params);
        w.f64s(&self.bac.y_theta);
        w.f64s(&self.bac.y_v);
    }
    fn read(&mut self, r: &mut Reader, _steps: u64) -> Result<()> {
        self.actor.read(r)?;
        r.f64s_into(&mut self.bac.critic.params, "critic parameters")?;
        r.f64s_into(&mut self.bac.y_theta, "actor trace")?;
        r.f64s_into(&mut self.bac.y_v, "critic trace")
    }
    fn clone_box(&self) -> Box<dyn Learner> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::Algorithm;

    const OBS: usize = 3;
    const ACT: usize = 2;

    /// A BAC whose critic is random everywhere (the paper's zero output layer would make every
    /// V(s) = 0 and hide which value a rule used), with traces already under way.
    fn setup() -> (BasicActorCritic, Mlp, Gaussian) {
        let mut rng = Rng::new(11, 0);
        let settings = Settings::paper(Algorithm::parse("bac").unwrap());
        let mut actor = Mlp::new(OBS, 5, ACT, &mut rng).unwrap();
        let mut critic = Mlp::new(OBS, 7, 1, &mut rng).unwrap();
        for p in actor.params.iter_mut().chain(critic.params.iter_mut()) {
            *p = 0.5 * rng.normal();
        }
        let mut bac = BasicActorCritic::new(critic, actor.params.len(), &settings).unwrap();
        bac.y_theta.iter_mut().for_each(|y| *y = rng.normal());
        bac.y_v.iter_mut().for_each(|y| *y = rng.normal());
        (bac, actor, Gaussian { sigma: 5.0 })
    }

    fn v(bac: &BasicActorCritic, s: &[f64]) -> f64 {
        let mut f = Forward::default();
        bac.critic.forward(Simd::detect(), s, &mut f);
        f.y[0]
    }

    /// d_t of one update from (s, a, r, s') ending as `end`, with the traces after it.
    fn step(end: End) -> (f64, f64, f64, BasicActorCritic) {
        let (mut bac, mut actor, policy) = setup();
        let (s, a, s_next) = ([0.3, -1.0, 0.5], [1.0, -2.0], [0.8, 0.1, -0.4]);
        let (v_s, v_next) = (v(&bac, &s), v(&bac, &s_next));
        let r = 0.7;
        let d = bac.update(Simd::detect(), &mut actor, &policy, &s, &a, r, &s_next, end);
        (d, r - v_s, r + bac.gamma * v_next - v_s, bac)
    }

    #[test]
    fn a_terminal_next_state_has_value_zero_and_restarts_the_traces() {
        let (d, without_next, with_next, bac) = step(End::Terminal);
        assert_ne!(
            without_next, with_next,
            "the setup must tell the two rules apart"
        );
        assert_eq!(d, without_next, "Alg. 1, step 4 with V(terminal) = 0");
        assert!(bac.y_theta.iter().chain(&bac.y_v).all(|&y| y == 0.0));
    }

    #[test]
    fn a_truncated_trial_bootstraps_from_the_next_state_and_restarts_the_traces() {
        let (d, without_next, with_next, bac) = step(End::Truncated);
        assert_ne!(without_next, with_next);
        assert_eq!(d, with_next, "a cut trial's next state keeps its value");
        assert!(bac.y_theta.iter().chain(&bac.y_v).all(|&y| y == 0.0));
    }

    #[test]
    fn a_continuing_trial_bootstraps_and_keeps_its_traces() {
        let (d, _, with_next, bac) = step(End::Continues);
        assert_eq!(d, with_next);
        assert!(bac.y_theta.iter().any(|&y| y != 0.0));
        assert!(bac.y_v.iter().any(|&y| y != 0.0));
    }

    #[test]
    fn traces_decay_by_gamma_lambda_then_take_the_gradient() {
        // Alg. 1, step 9: y_v := gamma lambda y_v + beta_v grad_v V(s_t; v). The bias of the
        // critic's output has gradient 1, so its trace entry is gamma lambda y + beta_v.
        let (before, _, _) = setup();
        let last = before.y_v.len() - 1;
        let y0 = before.y_v[last];
        let (_, _, _, after) = step(End::Continues);
        let want = before.gamma * before.lambda * y0 + before.beta_v;
        assert!(
            (after.y_v[last] - want).abs() < 1e-15,
            "{} vs {want}",
            after.y_v[last]
        );
    }
}
