//! Soft Actor-Critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications") for
//! high update ratios on small networks, with DroQ's dropout and LayerNorm in the critics as an
//! option: batched f32 networks ([`dense`], on the one product of [`matmul`]), [`adam`], the
//! tanh-squashed Gaussian policy ([`squashed`]), a ring replay buffer ([`buffer`]), the settings
//! ([`settings`]) and the learner ([`learner`]: construction and acting, the update, CrossQ's
//! joint pass, its checkpoint record), which [`adapter`] puts inside an [`crate::Agent`].
//!
//! ```
//! use felis_core::internals::{Reader, Sac, SacSettings, Writer};
//! let settings = SacSettings { learning_starts: 2, batch_size: 2, ..SacSettings::default() };
//! let mut sac = Sac::new(3, 1, settings, 0).unwrap();
//! let mut s = vec![0.1, -0.2, 0.3];
//! for _ in 0..4 {
//!     let a = sac.act(&s, true).unwrap(); // in [-action_bound, action_bound]
//!     let next = vec![s[1], s[2], a[0]];
//!     sac.observe(&s, &a, -a[0] * a[0], &next, false, false).unwrap();
//!     s = next;
//!     for _ in 0..sac.settings().updates_per_step {
//!         if sac.can_update() {
//!             let stats = sac.update().unwrap();
//!             assert!(stats.critic_loss.is_finite());
//!         }
//!     }
//! }
//! let mut w = Writer::new();
//! sac.encode(&mut w);
//! let bytes = w.finish().unwrap();
//! let mut r = Reader::open(&bytes).unwrap();
//! let resumed = Sac::decode(&mut r, sac.settings().clone()).unwrap();
//! assert_eq!(resumed.updates(), sac.updates());
//! ```
pub(crate) mod adam;
pub(crate) mod adapter;
pub(crate) mod batch_norm;
pub(crate) mod buffer;
pub(crate) mod dense;
mod f32_codec;
pub(crate) mod learner;
pub(crate) mod matmul;
#[cfg(test)]
mod pendulum;
pub(crate) mod settings;
pub(crate) mod squashed;

pub use learner::{Phase, Sac};
pub use settings::SacSettings;
