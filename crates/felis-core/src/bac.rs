//! The Basic Actor-Critic (Algorithm 1): sequential, with eligibility traces; it learns in
//! `observe`, once per step.
use crate::database::End;
use crate::kernels::Simd;
use crate::network::{Forward, Mlp};
use crate::policy::Gaussian;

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
    pub fn new(critic: Mlp, n_actor_params: usize, settings: &crate::Settings) -> Self {
        let n_critic = critic.params.len();
        BasicActorCritic {
            critic,
            y_theta: vec![0.0; n_actor_params],
            y_v: vec![0.0; n_critic],
            gamma: settings.gamma,
            lambda: settings.lambda,
            beta_theta: settings.beta_theta,
            beta_v: settings.beta_v,
            actor_fwd: Forward::default(),
            critic_fwd: Forward::default(),
            pair: Vec::new(),
            delta: Vec::new(),
            g: Vec::new(),
        }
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
