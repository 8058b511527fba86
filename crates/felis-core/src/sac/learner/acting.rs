//! What acting needs of a SAC learner, apart from it: the actor's shape and parameters phi, its
//! batch normalisation's running statistics (CrossQ), the action bound and `learning_starts`.
//! [`Sac::act`] and the snapshot [`SacPolicy`] compute their actions in the one function
//! [`policy_action`], so that a snapshot acts bit for bit as its learner did.
use super::{normals, Sac};
use crate::kernels::Simd;
use crate::learner::{ActingPolicy, MeanActor};
use crate::rng::Rng;
use crate::sac::batch_norm::EPS;
use crate::sac::batch_norm::{Mode, Stats};
use crate::sac::dense::{Mlp, Tape};
use crate::sac::squashed;

/// The action of the actor of shape `actor`, parameters `phi` and running statistics `stats`
/// for `state`, in [-1, 1]: `tanh(mu + sigma eps)` with the noise drawn from `explore` where it
/// is given, else the deterministic `tanh(mu)`. Not finite where the arithmetic failed.
#[allow(clippy::too_many_arguments)]
pub(super) fn policy_action(
    (actor, phi, stats): (&Mlp, &[f32], &Stats),
    act_dim: usize,
    state: &[f64],
    explore: Option<&mut Rng>,
    tape: &mut Tape,
    eps: &mut Vec<f32>,
) -> Vec<f32> {
    let s: Vec<f32> = state.iter().map(|&x| x as f32).collect();
    let bn = Some(Mode::Eval(stats));
    let out = actor.forward_with(phi, &s, 1, None, bn, tape);
    let mut a = vec![0.0f32; act_dim];
    match explore {
        Some(rng) => {
            normals(rng, act_dim, eps);
            squashed::sample(out, eps, act_dim, &mut a, &mut [0.0]);
        }
        None => squashed::mean_action(out, act_dim, &mut a),
    }
    a
}

/// [`MeanActor`] of an actor of shape `actor`, parameters `phi` and running statistics
/// `stats`, whose output row is `[mu (act_dim) | log sigma (act_dim)]`.
fn mean_actor(
    (actor, phi, stats): (&Mlp, &[f32], &Stats),
    act_dim: usize,
    bound: f64,
) -> MeanActor {
    let mut layers = actor.layers(phi, stats);
    let out = layers.last_mut().expect("an actor has an output layer");
    let n_out = out.n_out;
    out.weight = out
        .weight
        .chunks_exact(n_out)
        .flat_map(|row| &row[..act_dim])
        .copied()
        .collect();
    out.bias.truncate(act_dim);
    out.n_out = act_dim;
    MeanActor {
        layers,
        action_bound: bound,
        norm_eps: EPS,
    }
}

/// The uniform exploring action of the first `learning_starts` steps (as SB3's), in the
/// caller's units.
pub(super) fn uniform_action(rng: &mut Rng, act_dim: usize, bound: f64) -> Vec<f64> {
    (0..act_dim)
        .map(|_| (2.0 * rng.uniform() - 1.0) * bound)
        .collect()
}

/// A SAC learner's snapshot for acting ([`Sac::acting_policy`]).
#[derive(Clone, Debug)]
pub struct SacPolicy {
    actor: Mlp,
    phi: Vec<f32>,
    phi_stats: Stats,
    act_dim: usize,
    action_bound: f64,
    learning_starts: u64,
}

impl SacPolicy {
    /// The agent's adapter's action: `policy_action` in the caller's units, NaN where it is not
    /// finite (as the adapter's, which reports the learner's refusal so).
    fn action(&self, state: &[f64], explore: Option<&mut Rng>) -> Vec<f64> {
        let (mut tape, mut eps) = (Tape::default(), Vec::new());
        let policy = (&self.actor, &self.phi[..], &self.phi_stats);
        let a = policy_action(policy, self.act_dim, state, explore, &mut tape, &mut eps);
        if a.iter().any(|x| !x.is_finite()) {
            return vec![f64::NAN; self.act_dim];
        }
        a.iter().map(|&x| x as f64 * self.action_bound).collect()
    }
}

impl ActingPolicy for SacPolicy {
    fn mean_action(&self, _simd: Simd, state: &[f64]) -> Vec<f64> {
        self.action(state, None)
    }
    /// As the adapter's `sample`: uniform before `learning_starts` steps, then the squashed
    /// Gaussian; the log-density is not needed (0).
    fn sample(
        &self,
        state: &[f64],
        _: &[f64],
        steps: u64,
        rng: &mut Rng,
        action: &mut [f64],
    ) -> f64 {
        if steps < self.learning_starts {
            action.copy_from_slice(&uniform_action(rng, self.act_dim, self.action_bound));
        } else {
            action.copy_from_slice(&self.action(state, Some(rng)));
        }
        0.0
    }
    fn is_finite(&self, _simd: Simd) -> bool {
        self.phi.iter().all(|x| x.is_finite())
    }
}

impl Sac {
    /// The snapshot of what acting needs, which acts as [`act`](Self::act) does now.
    pub fn acting_policy(&self) -> SacPolicy {
        SacPolicy {
            actor: self.actor.clone(),
            phi: self.phi.clone(),
            phi_stats: self.phi_stats.clone(),
            act_dim: self.act_dim,
            action_bound: self.settings.action_bound,
            learning_starts: self.settings.learning_starts,
        }
    }

    /// The actor as [`act`](Self::act)`(state, false)` reads it now.
    pub fn mean_actor(&self) -> MeanActor {
        let policy = (&self.actor, &self.phi[..], &self.phi_stats);
        mean_actor(policy, self.act_dim, self.settings.action_bound)
    }

    /// The exploration stream `act(state, true)` draws from.
    pub fn explore_rng_mut(&mut self) -> &mut Rng {
        &mut self.explore_rng
    }
}
