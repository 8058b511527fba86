//! The estimators of the form (6) the engine replays: the trait, Replaying BAC's (Algorithm 3),
//! OLPOMDP's and Replaying QAC's.
use super::critic::Critic;
use super::window::Window;
use crate::error::Result;
use crate::kernels::Simd;
use crate::network::{Forward, Mlp};
use crate::settings::Settings;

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

/// Replaying BAC's estimator (Algorithm 3): z_{i,k} = d_{i+k}, the temporal difference of the
/// critic V(s; v), and G^v_i = grad_v V(s_i; v).
#[derive(Clone, Debug)]
pub struct ReplayingBac {
    pub critic: Critic,
}

impl ReplayingBac {
    /// With the critic as its own target (the paper).
    #[cfg(test)]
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
    pub(super) inputs: Vec<f64>,
}

impl ReplayingQac {
    /// `critic` takes a state and an action, concatenated; it is its own target (tau = 1).
    #[cfg(test)]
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
