//! felis-core: actor-critics with experience replay for real-time continuous control.
//!
//! A pure Rust implementation of P. Wawrzynski, "A Cat-Like Robot Real-Time Learning to Run":
//! arctan perceptrons ([`network`], on the kernels of [`kernels`]), the Gaussian policy
//! ([`policy`]), the Basic Actor-Critic of Algorithm 1 ([`bac`]), and the replay engine of
//! Algorithm 2 over a ring database ([`replay`], [`database`]) with its estimators: Replaying BAC
//! (Algorithm 3), OLPOMDP and Replaying QAC. [`Agent`] ties a [`learner::Learner`] to the
//! act / observe / learn loop and [`agent::checkpoint`] writes all of it.
//!
//! The algorithms are the rows of [`algorithms::REGISTRY`], their settings the rows of
//! [`settings::TABLE`]: a new learner is its module, one registry row and a table row for each
//! of its settings.
pub mod agent;
pub mod algorithms;
pub mod aligned;
pub mod atomic;
pub mod bac;
pub mod codec;
pub mod database;
pub mod error;
pub mod input;
pub mod kernels;
pub mod learner;
pub mod memory;
pub mod network;
pub mod policy;
pub mod replay;
pub mod rng;
pub mod sac;
pub mod settings;

pub use agent::Agent;
pub use algorithms::Algorithm;
pub use error::{Error, Result};
pub use kernels::Simd;
pub use learner::ReplayStats;
pub use settings::Settings;

pub const VERSION: &str = env!("CARGO_PKG_VERSION");
