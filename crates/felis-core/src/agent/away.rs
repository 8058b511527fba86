//! The stand-in in an [`Agent`](super::Agent)'s learner field while its learner is on the
//! asynchronous mode's thread (`agent::asynchronous`).
use crate::codec::{Reader, Writer};
use crate::error::Result;
use crate::input::Precision;
use crate::kernels::Simd;
use crate::learner::{ActingPolicy, Learner, ReplayStats, Transition};
use crate::network::Mlp;
use crate::policy::Gaussian;
use crate::rng::Rng;
use std::time::Instant;

/// What sits in the agent's learner field while the learner is on its thread: the facts the
/// caller's checks read (the inputs' precision, the step sizes' names, the parameters' count),
/// and no policy (the agent acts from the published one).
#[derive(Clone, Debug)]
pub(super) struct Away {
    pub precision: Precision,
    pub step_sizes: &'static str,
    pub n_parameters: usize,
}

const AWAY: &str = "the agent's learner is on its thread: the agent asks it through its seat";

impl Learner for Away {
    fn mean_action(&mut self, _: Simd, _: &[f64]) -> &[f64] {
        unreachable!("{AWAY}")
    }
    fn sample(&mut self, _: &[f64], _: &[f64], _: &mut Rng, _: &mut [f64]) -> f64 {
        unreachable!("{AWAY}")
    }
    fn acting_policy(&self) -> Box<dyn ActingPolicy> {
        unreachable!("{AWAY}")
    }
    fn observe(&mut self, _: Simd, _: &Transition) {
        unreachable!("{AWAY}")
    }
    fn cut_trial(&mut self) {
        unreachable!("{AWAY}")
    }
    fn replays_due(&self, _: u64) -> u64 {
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
        unreachable!("{AWAY}")
    }
    fn precision(&self) -> Precision {
        self.precision
    }
    fn step_sizes(&self) -> &'static str {
        self.step_sizes
    }
    fn gaussian_actor(&self) -> Option<(&Mlp, &Gaussian)> {
        None
    }
    fn value(&self, _: Simd, _: &[f64]) -> Option<f64> {
        None
    }
    fn n_parameters(&self) -> usize {
        self.n_parameters
    }
    fn is_finite(&self, _: Simd) -> bool {
        true
    }
    fn database_len(&self) -> usize {
        0
    }
    fn write(&self, _: &mut Writer) {
        unreachable!("{AWAY}")
    }
    fn read(&mut self, _: &mut Reader, _: u64) -> Result<()> {
        unreachable!("{AWAY}")
    }
    fn clone_box(&self) -> Box<dyn Learner> {
        Box::new(self.clone())
    }
}
