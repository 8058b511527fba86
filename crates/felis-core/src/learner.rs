//! What the agent asks of a learner, and the Gaussian arctan-perceptron actor felis's learners
//! share. A learner owns its policy and everything it adjusts; the agent owns the run around it
//! (counters, random streams, the action in flight), so a new learner is one module and one
//! row of [`crate::algorithms::REGISTRY`].
use crate::codec::{corrupt, Reader, Writer};
use crate::database::End;
use crate::error::{Error, Result};
use crate::input::Precision;
use crate::kernels::Simd;
use crate::network::{Forward, Mlp};
use crate::policy::Gaussian;
use crate::rng::Rng;
use crate::settings::Settings;
use std::time::Instant;

/// SAC's actor as its deterministic action reads it, for readers outside felis (an exported
/// policy): `a = action_bound tanh(mu(s))` in the caller's units, with `mu` the `layers` in
/// order (input first, in f32, the state rounded to f32), a ReLU after each hidden one. The
/// output layer holds `mu`'s columns only: the log-std's are not needed for the mean.
#[derive(Clone, Debug, PartialEq)]
pub struct MeanActor {
    pub layers: Vec<ActorLayer>,
    pub action_bound: f64,
    /// Batch normalisation's variance floor, where the layers have it.
    pub norm_eps: f32,
}

/// One linear layer of [`MeanActor`]: `y = x' W + b` with `W` input-major (`n_in x n_out`),
/// where `x'` is the input `x` itself or, with batch normalisation, `x` normalised by
/// [`InputNorm`].
#[derive(Clone, Debug, PartialEq)]
pub struct ActorLayer {
    pub n_in: usize,
    pub n_out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub input_norm: Option<InputNorm>,
}

/// A layer's batch normalisation as evaluation applies it, per input feature:
/// `x' = gain ((x - mean) / sqrt(var + norm_eps)) + bias`, with the running statistics `mean`
/// and `var` ([`MeanActor::norm_eps`]).
#[derive(Clone, Debug, PartialEq)]
pub struct InputNorm {
    pub gain: Vec<f32>,
    pub bias: Vec<f32>,
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
}

/// What a learner is built from: the sizes, its settings, and the random stream that
/// initialises its parameters.
pub struct Build<'a> {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub settings: &'a Settings,
    pub init: &'a mut Rng,
    /// Decoding a checkpoint: the bytes of it left to read, which must hold the learner's
    /// parameters; a size in its header that asks for more is damage, refused before anything
    /// is allocated for it (`check_stored`).
    pub stored_bytes: Option<usize>,
}

/// One completed transition (s_t, a_t, r_t, s_{t+1}) with ln pi(a_t; s_t, theta_t) at drawing.
pub struct Transition<'a> {
    pub state: &'a [f64],
    pub action: &'a [f64],
    pub logp: f64,
    pub reward: f64,
    pub next_state: &'a [f64],
    pub end: End,
}

/// Totals over the replays of a `learn` call, for diagnostics.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReplayStats {
    pub replays: u64,
    /// sum of the K drawn
    pub k_drawn: u64,
    /// terms summed (K + 1 unless the sum stopped early)
    pub terms: u64,
    /// terms whose cumulative density-ratio product was capped at b
    pub capped: u64,
    /// sum of |z_{i,k}| (|d| for Replaying BAC)
    pub abs_z: f64,
    /// sum over the replays of ln of the (uncapped) density-ratio product that weighs the last
    /// term (0 for a sum without terms: the empty product)
    pub ln_product_last: f64,
    /// replays with at least one capped term
    pub capped_replays: u64,
    /// sum over those replays of the index k of their first capped term
    pub first_capped_k: u64,
    /// sum over the replays of the age of tuple i: steps from it to the newest tuple
    pub age: u64,
    /// replays whose sum stopped before its K + 1 terms at a trial's end
    pub stopped_at_trial_end: u64,
    /// replays whose sum stopped before its K + 1 terms at the newest tuple (inside a trial)
    pub stopped_at_newest: u64,
}

impl ReplayStats {
    /// Adds `other`'s totals to these (the asynchronous mode's sums over its rounds).
    pub fn add(&mut self, other: &ReplayStats) {
        self.replays += other.replays;
        self.k_drawn += other.k_drawn;
        self.terms += other.terms;
        self.capped += other.capped;
        self.abs_z += other.abs_z;
        self.ln_product_last += other.ln_product_last;
        self.capped_replays += other.capped_replays;
        self.first_capped_k += other.first_capped_k;
        self.age += other.age;
        self.stopped_at_trial_end += other.stopped_at_trial_end;
        self.stopped_at_newest += other.stopped_at_newest;
    }
}

/// What acting needs of a learner's policy and nothing else: a snapshot of its parameters that a
/// learner hands out ([`Learner::acting_policy`]), so that an agent can act on one thread from
/// the newest snapshot while the learner updates on another (the agent's asynchronous mode). Its
/// mean action and its exploring draw are, bit for bit, the learner's own
/// [`Learner::mean_action`] and [`Learner::sample`] with the same parameters and random stream.
pub trait ActingPolicy: std::fmt::Debug + Send + Sync {
    /// mu(s), the policy's mean action for `state`, as [`Learner::mean_action`].
    fn mean_action(&self, simd: Simd, state: &[f64]) -> Vec<f64>;
    /// Draws an exploring action for `state` (whose mean action is `mean`) into `action` from
    /// `rng` (the learner's [`Learner::exploration_stream`] where it has one, else the agent's);
    /// returns its log-density, as [`Learner::sample`]. `steps`: the transitions observed so far
    /// (SAC draws uniform actions before `learning_starts`).
    fn sample(
        &self,
        state: &[f64],
        mean: &[f64],
        steps: u64,
        rng: &mut Rng,
        action: &mut [f64],
    ) -> f64;
    /// Whether its parameters are finite.
    fn is_finite(&self, simd: Simd) -> bool;
}

/// A learner: its policy, what it learns from each transition, and its state in a checkpoint.
pub trait Learner: std::fmt::Debug + Send + Sync {
    /// mu(s), the policy's mean action for `state`.
    fn mean_action(&mut self, simd: Simd, state: &[f64]) -> &[f64];
    /// Draws an exploring action for `state` (whose mean action is `mean`) into `action`;
    /// returns its log-density.
    fn sample(&mut self, state: &[f64], mean: &[f64], rng: &mut Rng, action: &mut [f64]) -> f64;
    /// A snapshot of what acting needs (the actor's parameters, the exploration's), which acts
    /// as this learner does now and is not changed by its later updates.
    fn acting_policy(&self) -> Box<dyn ActingPolicy>;
    /// The random stream `sample` draws from where the learner keeps its own (SAC's, which then
    /// ignores the agent's); `None`: it draws from the agent's.
    fn exploration_stream(&mut self) -> Option<&mut Rng> {
        None
    }
    /// Learns from (or stores) one transition.
    fn observe(&mut self, simd: Simd, t: &Transition);
    /// The next state does not follow the last transition: its trial ended there.
    fn cut_trial(&mut self);
    /// Replays (or updates) due after `steps` transitions, by default (0: it learns in observe).
    fn replays_due(&self, steps: u64) -> u64;
    /// Up to `n` replays, stopping at `deadline`, their totals added to `stats` (so that a
    /// `learn` in slices sums them in the same order as one call). An error is an update the
    /// learner refused to apply (it would have made its parameters non-finite): the learner is
    /// sound, and can act, learn on and be saved.
    fn learn(
        &mut self,
        simd: Simd,
        n: u64,
        deadline: Option<Instant>,
        rng: &mut Rng,
        stats: &mut ReplayStats,
    ) -> Result<()>;
    /// The largest magnitude of a state or reward the learner's arithmetic holds.
    fn precision(&self) -> Precision {
        crate::input::F64
    }
    /// The settings that set the size of its steps, for the advice when learning diverges.
    fn step_sizes(&self) -> &'static str {
        "beta_theta / beta_v"
    }
    /// The arctan-perceptron actor and its Gaussian, for the learners that have them.
    fn gaussian_actor(&self) -> Option<(&Mlp, &Gaussian)>;
    /// SAC's actor as its deterministic action reads it, for the learners that have one.
    fn mean_actor(&self) -> Option<MeanActor> {
        None
    }
    /// V(state; v), for the learners whose critic is of the state alone.
    fn value(&self, simd: Simd, state: &[f64]) -> Option<f64>;
    /// The arctan-perceptron critic, for the learners that have one (for diagnostics).
    fn critic(&self) -> Option<&Mlp> {
        None
    }
    /// Learned parameters (actor and critic).
    fn n_parameters(&self) -> usize;
    /// Whether learning has not diverged: every learned parameter, and the discounted sum of
    /// temporal differences the last update took, are finite.
    fn is_finite(&self, simd: Simd) -> bool;
    /// Transitions kept for replay (0 for a learner without a database).
    fn database_len(&self) -> usize;
    /// Appends everything the learner needs to continue exactly.
    fn write(&self, w: &mut Writer);
    /// Reads what `write` wrote into this freshly built learner; `steps` is the agent's t.
    fn read(&mut self, r: &mut Reader, steps: u64) -> Result<()>;
    fn clone_box(&self) -> Box<dyn Learner>;
}

impl Clone for Box<dyn Learner> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

/// The paper's actor: a ~ N(mu(s; theta), sigma^2 I) with an arctan perceptron mu.
#[derive(Clone, Debug)]
pub(crate) struct GaussianActor {
    pub mlp: Mlp,
    pub policy: Gaussian,
    fwd: Forward,
}

impl GaussianActor {
    /// The actor of `b`'s sizes (`actor_hidden` units, `sigma`), initialised first from
    /// `b.init`.
    pub fn build(b: &mut Build) -> Result<Self> {
        let hidden = b.settings.count("actor_hidden");
        Ok(GaussianActor {
            mlp: Mlp::new(b.obs_dim, hidden, b.act_dim, b.init)?,
            policy: Gaussian {
                sigma: b.settings.value("sigma"),
            },
            fwd: Forward::default(),
        })
    }

    pub fn mean_action(&mut self, simd: Simd, state: &[f64]) -> &[f64] {
        self.mlp.forward(simd, state, &mut self.fwd);
        &self.fwd.y[..self.mlp.n_out]
    }

    /// The snapshot acting needs: the arctan perceptron and its Gaussian.
    pub fn acting_policy(&self) -> Box<dyn ActingPolicy> {
        Box::new(ArctanPolicy {
            mlp: self.mlp.clone(),
            policy: self.policy,
        })
    }

    pub fn write(&self, w: &mut Writer) {
        w.f64s(&self.mlp.params);
    }

    pub fn read(&mut self, r: &mut Reader) -> Result<()> {
        r.f64s_into(&mut self.mlp.params, "actor parameters")
    }
}

/// [`GaussianActor`]'s snapshot for acting: a ~ N(mu(s; theta), sigma^2 I) of a copy of theta.
#[derive(Clone, Debug)]
pub(crate) struct ArctanPolicy {
    mlp: Mlp,
    policy: Gaussian,
}

impl ActingPolicy for ArctanPolicy {
    fn mean_action(&self, simd: Simd, state: &[f64]) -> Vec<f64> {
        let mut fwd = Forward::default();
        self.mlp.forward(simd, state, &mut fwd);
        fwd.y[..self.mlp.n_out].to_vec()
    }
    fn sample(&self, _: &[f64], mean: &[f64], _: u64, rng: &mut Rng, action: &mut [f64]) -> f64 {
        self.policy.sample(mean, rng, action)
    }
    fn is_finite(&self, simd: Simd) -> bool {
        self.mlp.is_finite(simd)
    }
}

/// Refuses networks too large to allocate, before an abort of the process would: an actor of
/// `actor_hidden` units and a critic of `critic_hidden` units over `critic_inputs` inputs.
pub(crate) fn check_network_sizes(
    b: &Build,
    critic_inputs: usize,
    critic_hidden: usize,
) -> Result<()> {
    let (o, a) = (b.obs_dim as f64, b.act_dim as f64);
    let ha = b.settings.count("actor_hidden") as f64;
    let (ci, hc) = (critic_inputs as f64, critic_hidden as f64);
    let critic = if critic_hidden == 0 {
        0.0
    } else {
        (ci + 1.0) * hc + (hc + 1.0)
    };
    let parameters = (o + 1.0) * ha + a * (ha + 1.0) + critic;
    check_stored(b, parameters, 8.0)?;
    if parameters > 1e9 {
        return Err(Error::Setting(format!(
            "networks of {parameters:.3e} parameters for obs_dim {}, act_dim {}, actor_hidden {ha}, critic_hidden {hc}: more than 1e9; use smaller sizes",
            b.obs_dim, b.act_dim
        )));
    }
    Ok(())
}

/// Refuses to build, for a checkpoint of `b.stored_bytes` bytes, a learner of `parameters`
/// parameters stored in `bytes_each` bytes each that it cannot hold: its header was edited.
pub(crate) fn check_stored(b: &Build, parameters: f64, bytes_each: f64) -> Result<()> {
    match b.stored_bytes {
        Some(bytes) if parameters * bytes_each > bytes as f64 => Err(corrupt(&format!(
            "its header's sizes (obs_dim {}, act_dim {}, the settings') give {parameters:.0} parameters, more than the {bytes} bytes left in it hold",
            b.obs_dim, b.act_dim
        ))),
        _ => Ok(()),
    }
}
