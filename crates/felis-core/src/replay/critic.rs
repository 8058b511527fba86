//! The critic of the estimators that have one, and the target its replayed sums bootstrap from.
use crate::aligned::AlignedVec;
use crate::error::Result;
use crate::kernels::Simd;
use crate::network::{Forward, Mlp};
use crate::settings::Settings;

/// The critic values a replayed sum bootstraps from \[ours\]: those of every state of the window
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
    pub(super) fwd: Forward,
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
    pub(super) fwd: Forward,
    pub(super) g: Vec<f64>,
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
    pub(super) fn of(net: Mlp, s: &Settings) -> Result<Self> {
        let target = Target::of(&net, s.value("target_tau"))?;
        Ok(Critic {
            target,
            ..Critic::new(net, s.value("gamma"), s.value("beta_v"))
        })
    }

    /// The critic's value at the first row of `inputs` and the values bootstrapped from at the
    /// others ([`Target::values`]).
    pub(super) fn values(&mut self, simd: Simd, inputs: &[f64]) -> (f64, &[f64]) {
        self.target.values(simd, &self.net, inputs, &mut self.fwd)
    }

    /// v := v + beta_v step grad_v (the critic at `first`, the first row of the last
    /// [`Critic::values`]) SUM.
    pub(super) fn step(&mut self, simd: Simd, first: &[f64], sum: f64, step: f64) {
        let scale = self.beta_v * step * sum;
        let net = &mut self.net;
        net.step_along_gradient(simd, first, &self.fwd, 0, &[1.0], scale, &mut self.g);
    }
}
