//! Soft Actor-Critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications") for
//! high update ratios on small networks, with DroQ's dropout and LayerNorm in the critics as an
//! option: batched f32 networks ([`dense`], on the one product of [`matmul`]), [`adam`], the
//! tanh-squashed Gaussian policy ([`squashed`]), a ring replay buffer ([`buffer`]), the settings
//! ([`settings`]) and the learner ([`learner`]).
pub mod adam;
pub mod buffer;
pub mod dense;
mod f32_codec;
pub mod learner;
pub mod matmul;
#[cfg(test)]
mod pendulum;
pub mod settings;
pub mod squashed;
