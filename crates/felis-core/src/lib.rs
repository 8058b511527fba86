//! felis-core: actor-critics with experience replay for real-time continuous control.
//!
//! A pure Rust implementation of P. Wawrzynski, "A Cat-Like Robot Real-Time Learning to Run".
//! The modules, top to bottom; each imports only from those below it (`tests/floor_plan.rs`
//! holds them to it). The public ones are what a user of the crate needs; the others are the
//! crate's own (`--document-private-items` shows them):
//!
//! - [`agent`]: the [`Agent`] the bindings drive, tying a [`learner::Learner`] to the act /
//!   observe / learn loop, and its checkpoint format (`agent::checkpoint`).
//! - [`algorithms`]: the registry, one row per algorithm ([`algorithms::REGISTRY`]) naming how
//!   its learner is built.
//! - The learners: the Basic Actor-Critic of Algorithm 1 (`bac`); the replay engine of
//!   Algorithm 2 and its estimators, Replaying BAC (Algorithm 3), OLPOMDP and Replaying QAC
//!   (`replay`); and SAC with its CrossQ and DroQ options (`sac`).
//! - [`learner`]: the contract every learner meets, with its statistics ([`ReplayStats`]).
//! - [`settings`]: the one table of settings ([`settings::TABLE`]), a leaf that names the
//!   algorithms and imports none of them.
//! - Shared parts: arctan perceptrons (`network`, on the kernels of `kernels`, whose
//!   instruction sets [`Simd`] chooses and whose peak [`peak_gflops`] measures), the ring
//!   database (`database`), the Gaussian policy (`policy`), `rng`, the checkpoint records
//!   (`codec`), `aligned` buffers, `atomic` file writes, `memory`, `input` checks and
//!   [`error`].
//!
//! A new learner is its module, one registry row and a table row for each of its settings.
//!
//! A control loop makes three calls a step, as on a robot: `act` for the action to send,
//! `observe` with what the step gave, and `learn` until its time is up.
//!
//! ```
//! use felis_core::{Agent, Algorithm, Settings, Simd};
//! use std::time::{Duration, Instant};
//!
//! let settings = Settings::paper(Algorithm::parse("replaying-bac")?); // c0 = 30, ...
//! let mut agent = Agent::new(settings, 3, 1, 0, Simd::detect())?;
//! let mut state = vec![0.0; 3];
//! for _ in 0..100 {
//!     let action = agent.act(&state, true)?; // a ~ N(mu(s), 5^2 I)
//!     let next_state = vec![state[1], state[2], action[0].tanh()];
//!     let reward = -next_state.iter().map(|x| x * x).sum::<f64>();
//!     agent.observe(reward, &next_state, false, false)?;
//!     let deadline = Instant::now() + Duration::from_millis(8);
//!     agent.learn(None, Some(deadline))?; // nu(t) replays, or fewer if time runs out
//!     state = next_state;
//! }
//! assert_eq!(agent.steps(), 100);
//! assert!(agent.database_len() == 100 && agent.act(&state, false)?[0].is_finite());
//! # Ok::<(), felis_core::Error>(())
//! ```
pub mod agent;
pub mod algorithms;
pub(crate) mod aligned;
pub(crate) mod atomic;
pub(crate) mod bac;
pub(crate) mod codec;
pub(crate) mod database;
pub mod error;
pub(crate) mod input;
pub(crate) mod kernels;
pub mod learner;
pub(crate) mod memory;
pub(crate) mod network;
pub(crate) mod policy;
pub(crate) mod replay;
pub(crate) mod rng;
pub(crate) mod sac;
pub mod settings;

pub use agent::Agent;
pub use algorithms::Algorithm;
pub use error::{Error, Result};
pub use kernels::peak::peak_gflops;
pub use kernels::Simd;
pub use learner::ReplayStats;
pub use settings::Settings;

/// The crate's version (Cargo's), which the bindings report as `felis.__version__`.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// Not API: the crate's own parts that its benchmarks (`benches/`), integration tests (`tests/`)
/// and the examples in the docs of its private modules reach, since those are compiled outside
/// the crate; and the types that the learner contract and [`Agent`]'s accessors name. Hidden
/// from the docs; may change at any time.
#[doc(hidden)]
pub mod internals {
    pub use crate::codec::{fnv1a, Reader, Writer};
    pub use crate::database::End;
    pub use crate::input::Precision;
    pub use crate::kernels::{atan_slice, hidden_layer, linear_layer};
    pub use crate::network::{Forward, Mlp};
    pub use crate::policy::Gaussian;
    pub use crate::rng::Rng;
    pub use crate::sac::matmul::{matmul, Op};
    pub use crate::sac::{Phase, Sac, SacSettings};

    use crate::{Agent, ReplayStats, Result};
    use std::time::{Duration, Instant};

    /// [`Agent::learn`] in slices of at most `slice` (`learn`'s are
    /// [`POLL_INTERVAL`](crate::agent::POLL_INTERVAL)), or in one call of the learner with no
    /// slice (`None`): for the benchmark of what slicing costs.
    pub fn learn_in_slices(
        agent: &mut Agent,
        max_replays: Option<u64>,
        deadline: Option<Instant>,
        slice: Option<Duration>,
    ) -> Result<ReplayStats> {
        agent.learn_in_slices(max_replays, deadline, slice, || Ok(()))
    }
}
