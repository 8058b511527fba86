//! The agent a control loop drives: `act`, `observe`, `learn`, and checkpoints of all of it.
use crate::bac::BasicActorCritic;
use crate::codec::{self, Reader, Writer};
use crate::database::{Database, End};
use crate::error::{Error, Result};
use crate::kernels::Simd;
use crate::network::{Forward, Mlp};
use crate::policy::Gaussian;
use crate::replay::{
    Estimator, Olpomdp, ReplayEngine, ReplaySettings, ReplayStats, ReplayingBac, ReplayingQac,
};
use crate::rng::Rng;
use crate::settings::{Algorithm, Settings};
use std::time::Instant;

// Random streams of one seed: network initialisation, exploration noise, replay draws. Keeping
// exploration apart from replay makes the actions' noise independent of how many replays the
// real-time clock allowed.
const STREAM_INIT: u64 = 0;
const STREAM_ACT: u64 = 1;
const STREAM_REPLAY: u64 = 2;

#[derive(Clone, Debug)]
enum ReplayEstimator {
    ReplayingBac(Box<ReplayingBac>),
    Olpomdp(Olpomdp),
    ReplayingQac(Box<ReplayingQac>),
}

#[derive(Clone, Debug)]
enum Learner {
    Sequential(Box<BasicActorCritic>),
    Replay {
        engine: Box<ReplayEngine>,
        estimator: ReplayEstimator,
        settings: ReplaySettings,
    },
}

/// What `act` drew, waiting for `observe` to complete the transition.
#[derive(Clone, Debug, PartialEq)]
struct Pending {
    state: Vec<f64>,
    action: Vec<f64>,
    /// ln pi(a_t; s_t, theta_t), from the parameters at the moment of drawing
    logp: f64,
}

/// An actor-critic agent: the policy, the learner, and the state of the run.
#[derive(Clone, Debug)]
pub struct Agent {
    algorithm: Algorithm,
    settings: Settings,
    obs_dim: usize,
    act_dim: usize,
    seed: u64,
    simd: Simd,
    actor: Mlp,
    policy: Gaussian,
    learner: Learner,
    /// t: transitions observed over the whole run
    steps: u64,
    trials: u64,
    pending: Option<Pending>,
    /// s_{t+1} of the last transition while its trial goes on; the next act() should start there
    expected_state: Option<Vec<f64>>,
    act_rng: Rng,
    replay_rng: Rng,
    fwd: Forward,
}

fn check_vector(name: &str, v: &[f64], len: usize) -> Result<()> {
    if v.len() != len {
        return Err(Error::Input(format!(
            "{name} has {} values but the agent was made for {len}",
            v.len()
        )));
    }
    if let Some(k) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::Input(format!(
            "{name}[{k}] is {}: states and rewards must be finite numbers",
            v[k]
        )));
    }
    Ok(())
}

impl Agent {
    /// A fresh agent with the paper's initialisation, seeded by `seed`.
    pub fn new(
        algorithm: Algorithm,
        obs_dim: usize,
        act_dim: usize,
        settings: Settings,
        seed: u64,
        simd: Simd,
    ) -> Result<Self> {
        settings.validate(algorithm)?;
        if obs_dim == 0 || act_dim == 0 {
            return Err(Error::Setting(format!(
                "obs_dim and act_dim must be >= 1 (got {obs_dim} and {act_dim})"
            )));
        }
        // Sizes that cannot be allocated are refused here, not by an abort of the process.
        let (o, a) = (obs_dim as f64, act_dim as f64);
        let (ha, hc) = (settings.actor_hidden as f64, settings.critic_hidden as f64);
        let parameters = (o + 1.0) * ha + a * (ha + 1.0) + (o + a + 1.0) * hc + (hc + 1.0);
        if parameters > 1e9 {
            return Err(Error::Setting(format!(
                "networks of {parameters:.3e} parameters for obs_dim {obs_dim}, act_dim {act_dim}, actor_hidden {}, critic_hidden {}: more than 1e9; use smaller sizes",
                settings.actor_hidden, settings.critic_hidden
            )));
        }
        if algorithm.replays() {
            let bytes = settings.database_size as f64 * (2 * obs_dim + act_dim + 3) as f64 * 8.0;
            if bytes > 64e9 {
                return Err(Error::Setting(format!(
                    "database_size {} would take {:.0} GB for these state sizes; lower it",
                    settings.database_size,
                    bytes / 1e9
                )));
            }
        }
        let mut init = Rng::new(seed, STREAM_INIT);
        let actor = Mlp::new(obs_dim, settings.actor_hidden, act_dim, &mut init);
        let learner = match algorithm {
            Algorithm::Bac => {
                let critic = Mlp::new(obs_dim, settings.critic_hidden, 1, &mut init);
                Learner::Sequential(Box::new(BasicActorCritic::new(
                    critic,
                    actor.params.len(),
                    &settings,
                )))
            }
            Algorithm::ReplayingBac | Algorithm::Olpomdp | Algorithm::ReplayingQac => {
                let db = Database::new(settings.database_size, obs_dim, act_dim);
                let estimator = match algorithm {
                    Algorithm::ReplayingBac => {
                        let critic = Mlp::new(obs_dim, settings.critic_hidden, 1, &mut init);
                        let e = ReplayingBac::new(critic, settings.gamma, settings.beta_v);
                        ReplayEstimator::ReplayingBac(Box::new(e))
                    }
                    Algorithm::ReplayingQac => {
                        let inputs = obs_dim + act_dim;
                        let critic = Mlp::new(inputs, settings.critic_hidden, 1, &mut init);
                        let e = ReplayingQac::new(critic, settings.gamma, settings.beta_v);
                        ReplayEstimator::ReplayingQac(Box::new(e))
                    }
                    _ => ReplayEstimator::Olpomdp(Olpomdp),
                };
                Learner::Replay {
                    engine: Box::new(ReplayEngine::new(db)),
                    estimator,
                    settings: ReplaySettings {
                        alpha: settings.alpha,
                        rho: settings.rho,
                        b: settings.b,
                        beta_theta: settings.beta_theta,
                    },
                }
            }
        };
        Ok(Agent {
            algorithm,
            policy: Gaussian {
                sigma: settings.sigma,
            },
            settings,
            obs_dim,
            act_dim,
            seed,
            simd,
            actor,
            learner,
            steps: 0,
            trials: 0,
            pending: None,
            expected_state: None,
            act_rng: Rng::new(seed, STREAM_ACT),
            replay_rng: Rng::new(seed, STREAM_REPLAY),
            fwd: Forward::default(),
        })
    }

    pub fn algorithm(&self) -> Algorithm {
        self.algorithm
    }
    pub fn settings(&self) -> &Settings {
        &self.settings
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
    pub fn simd(&self) -> Simd {
        self.simd
    }
    /// t: transitions observed so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// Trials ended so far (a terminal or truncated transition ends one).
    pub fn trials(&self) -> u64 {
        self.trials
    }
    pub fn actor(&self) -> &Mlp {
        &self.actor
    }
    /// The critic, for the algorithms that have one.
    pub fn critic(&self) -> Option<&Mlp> {
        match &self.learner {
            Learner::Sequential(bac) => Some(&bac.critic),
            Learner::Replay {
                estimator: ReplayEstimator::ReplayingBac(e),
                ..
            } => Some(&e.critic),
            Learner::Replay {
                estimator: ReplayEstimator::ReplayingQac(e),
                ..
            } => Some(&e.critic),
            Learner::Replay { .. } => None,
        }
    }
    /// Transitions in the database (0 for the sequential BAC).
    pub fn database_len(&self) -> usize {
        match &self.learner {
            Learner::Replay { engine, .. } => engine.db.len(),
            Learner::Sequential(_) => 0,
        }
    }
    /// nu(t): the replays `learn` does by default now.
    pub fn replays_due(&self) -> u64 {
        if self.algorithm.replays() {
            self.settings.replays_per_step(self.steps)
        } else {
            0
        }
    }

    /// V(state; v) of the critic.
    pub fn value(&self, state: &[f64]) -> Result<f64> {
        check_vector("state", state, self.obs_dim)?;
        let simd = self.simd;
        // Replaying QAC's critic is Q(s, a): it has no value of a state alone.
        let critic = self
            .critic()
            .filter(|c| c.n_in == self.obs_dim)
            .ok_or_else(|| {
                Error::Usage(format!(
                    "{} has no critic of the state alone",
                    self.algorithm
                ))
            })?;
        let mut f = Forward::default();
        critic.forward(simd, state, &mut f);
        Ok(f.y[0])
    }

    /// Alg. 1/2/3, step 1: the action for `state`. Exploring draws a ~ pi(.; s, theta) and
    /// records it for the `observe` that must follow; otherwise returns mu(s) and records nothing.
    pub fn act(&mut self, state: &[f64], explore: bool) -> Result<Vec<f64>> {
        check_vector("state", state, self.obs_dim)?;
        self.actor.forward(self.simd, state, &mut self.fwd);
        let mu = &self.fwd.y[..self.act_dim];
        if mu.iter().any(|m| !m.is_finite()) {
            return Err(Self::diverged());
        }
        if !explore {
            return Ok(mu.to_vec());
        }
        if self.pending.is_some() {
            return Err(Error::Usage(
                "act() was called twice without observe(): after each exploring act(), call observe(reward, next_state, terminal, truncated)".into(),
            ));
        }
        // A state that is not where the last transition led ends that trial there (as a
        // truncation): replayed sums stop at it, and BAC's traces restart.
        if let Some(expected) = self.expected_state.take() {
            if expected != state {
                match &mut self.learner {
                    Learner::Replay { engine, .. } => engine.db.cut_newest(),
                    Learner::Sequential(bac) => bac.restart_traces(),
                }
                self.trials += 1;
            }
        }
        let mut action = vec![0.0; self.act_dim];
        let logp = self.policy.sample(mu, &mut self.act_rng, &mut action);
        self.pending = Some(Pending {
            state: state.to_vec(),
            action: action.clone(),
            logp,
        });
        Ok(action)
    }

    /// Alg. 1/2, step 2: the outcome of the last exploring action. BAC learns here (Alg. 1 steps
    /// 3-10); the replaying algorithms register the tuple in the database (Alg. 2 steps 2-3).
    pub fn observe(
        &mut self,
        reward: f64,
        next_state: &[f64],
        terminal: bool,
        truncated: bool,
    ) -> Result<()> {
        if self.pending.is_none() {
            return Err(Error::Usage(
                "observe() without a preceding act(state, explore=True): nothing to complete"
                    .into(),
            ));
        }
        check_vector("reward", &[reward], 1)?;
        check_vector("next_state", next_state, self.obs_dim)?;
        let p = self.pending.take().expect("checked above");
        let end = if terminal {
            End::Terminal
        } else if truncated {
            End::Truncated
        } else {
            End::Continues
        };
        match &mut self.learner {
            Learner::Sequential(bac) => {
                let d = bac.update(
                    self.simd,
                    &mut self.actor,
                    &self.policy,
                    &p.state,
                    &p.action,
                    reward,
                    next_state,
                    end,
                );
                // A non-finite parameter makes V, and so d, non-finite: a scan of all the
                // parameters every step would cost more than the update itself.
                if !d.is_finite() {
                    return Err(Self::diverged());
                }
            }
            Learner::Replay { engine, .. } => {
                engine
                    .db
                    .push(&p.state, &p.action, p.logp, reward, next_state, end);
            }
        }
        self.steps += 1;
        if end == End::Continues {
            self.expected_state = Some(next_state.to_vec());
        } else {
            self.trials += 1;
        }
        Ok(())
    }

    /// Alg. 2, step 4: `max_replays` replays (nu(t) if `None`), stopping early at `deadline`.
    /// The sequential BAC has nothing to replay and returns empty statistics.
    pub fn learn(
        &mut self,
        max_replays: Option<u64>,
        deadline: Option<Instant>,
    ) -> Result<ReplayStats> {
        let n = max_replays.unwrap_or_else(|| self.replays_due());
        let mut stats = ReplayStats::default();
        let Learner::Replay {
            engine,
            estimator,
            settings,
        } = &mut self.learner
        else {
            return Ok(stats);
        };
        if engine.db.is_empty() {
            return Ok(stats);
        }
        let (simd, actor, policy, rng) = (
            self.simd,
            &mut self.actor,
            &self.policy,
            &mut self.replay_rng,
        );
        fn run<E: Estimator>(
            n: u64,
            deadline: Option<Instant>,
            mut replay: impl FnMut(&mut E, &mut ReplayStats),
            estimator: &mut E,
            stats: &mut ReplayStats,
        ) {
            for _ in 0..n {
                if deadline.is_some_and(|d| Instant::now() >= d) {
                    break;
                }
                replay(estimator, stats);
            }
        }
        macro_rules! replays {
            ($e:expr) => {
                run(
                    n,
                    deadline,
                    |e, st| engine.replay_once(simd, actor, policy, e, settings, rng, st),
                    $e,
                    &mut stats,
                )
            };
        }
        match estimator {
            ReplayEstimator::ReplayingBac(e) => replays!(e.as_mut()),
            ReplayEstimator::Olpomdp(e) => replays!(e),
            ReplayEstimator::ReplayingQac(e) => replays!(e.as_mut()),
        }
        self.check_finite()?;
        Ok(stats)
    }

    fn check_finite(&self) -> Result<()> {
        let simd = self.simd;
        if self.actor.is_finite(simd) && self.critic().is_none_or(|c| c.is_finite(simd)) {
            Ok(())
        } else {
            Err(Self::diverged())
        }
    }

    fn diverged() -> Error {
        Error::Diverged(
            "learning diverged: the parameters are no longer finite; lower beta_theta / beta_v or scale the rewards down, and restart from a checkpoint".into(),
        )
    }

    // -----------------------------------------------------------------------------------------
    // checkpoints

    /// Everything needed to continue exactly: settings, parameters, traces, database, counters,
    /// the action in flight and the random generators' states.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w = Writer::new();
        w.str(self.algorithm.name());
        w.u64(self.obs_dim as u64);
        w.u64(self.act_dim as u64);
        w.u64(self.seed);
        for key in Settings::KEYS {
            w.f64(self.settings.get(key).expect("known key"));
        }
        w.u64(self.steps);
        w.u64(self.trials);
        for rng in [&self.act_rng, &self.replay_rng] {
            for word in rng.state() {
                w.u64(word);
            }
        }
        w.f64s(&self.actor.params);
        w.bool(self.pending.is_some());
        if let Some(p) = &self.pending {
            w.f64s(&p.state);
            w.f64s(&p.action);
            w.f64(p.logp);
        }
        w.bool(self.expected_state.is_some());
        if let Some(s) = &self.expected_state {
            w.f64s(s);
        }
        match &self.learner {
            Learner::Sequential(bac) => {
                w.f64s(&bac.critic.params);
                w.f64s(&bac.y_theta);
                w.f64s(&bac.y_v);
            }
            Learner::Replay {
                engine, estimator, ..
            } => {
                engine.db.write(&mut w);
                match estimator {
                    ReplayEstimator::ReplayingBac(e) => w.f64s(&e.critic.params),
                    ReplayEstimator::ReplayingQac(e) => w.f64s(&e.critic.params),
                    ReplayEstimator::Olpomdp(_) => {}
                }
            }
        }
        w.finish()
    }

    /// The agent `to_bytes` wrote, to run with the kernels of `simd`.
    pub fn from_bytes(bytes: &[u8], simd: Simd) -> Result<Self> {
        let mut r = Reader::open(bytes)?;
        let algorithm = Algorithm::parse(&r.str()?)
            .map_err(|e| Error::Checkpoint(format!("corrupt felis checkpoint: {e}")))?;
        let (obs_dim, act_dim, seed) = (r.usize()?, r.usize()?, r.u64()?);
        let mut settings = Settings::paper(algorithm);
        for key in Settings::KEYS {
            let v = r.f64()?;
            if algorithm.keys().contains(&key) {
                settings
                    .set(algorithm, key, v)
                    .map_err(|e| Error::Checkpoint(format!("corrupt felis checkpoint: {e}")))?;
            }
        }
        let mut agent = Agent::new(algorithm, obs_dim, act_dim, settings, seed, simd)
            .map_err(|e| Error::Checkpoint(format!("corrupt felis checkpoint: {e}")))?;
        agent.steps = r.u64()?;
        agent.trials = r.u64()?;
        let mut rng = || -> Result<Rng> {
            let s = [r.u64()?, r.u64()?, r.u64()?, r.u64()?];
            Rng::from_state(s)
                .ok_or_else(|| Error::Checkpoint("corrupt felis checkpoint (rng)".into()))
        };
        agent.act_rng = rng()?;
        agent.replay_rng = rng()?;
        let n_actor = agent.actor.params.len();
        agent.actor.params = r.f64s_of(n_actor, "actor parameters")?.into();
        if r.bool()? {
            agent.pending = Some(Pending {
                state: r.f64s_of(obs_dim, "pending state")?,
                action: r.f64s_of(act_dim, "pending action")?,
                logp: r.f64()?,
            });
        }
        if r.bool()? {
            agent.expected_state = Some(r.f64s_of(obs_dim, "expected state")?);
        }
        match &mut agent.learner {
            Learner::Sequential(bac) => {
                let n = bac.critic.params.len();
                bac.critic.params = r.f64s_of(n, "critic parameters")?.into();
                bac.y_theta = r.f64s_of(n_actor, "actor trace")?;
                bac.y_v = r.f64s_of(n, "critic trace")?;
            }
            Learner::Replay {
                engine, estimator, ..
            } => {
                let db = Database::read(&mut r)?;
                if db.capacity() != agent.settings.database_size
                    || db.len() as u64 > agent.steps
                    || db.dims() != (obs_dim, act_dim)
                {
                    return Err(Error::Checkpoint(
                        "corrupt felis checkpoint (database does not match the settings)".into(),
                    ));
                }
                engine.db = db;
                let critic = match estimator {
                    ReplayEstimator::ReplayingBac(e) => Some(&mut e.critic),
                    ReplayEstimator::ReplayingQac(e) => Some(&mut e.critic),
                    ReplayEstimator::Olpomdp(_) => None,
                };
                if let Some(critic) = critic {
                    let n = critic.params.len();
                    critic.params = r.f64s_of(n, "critic parameters")?.into();
                }
            }
        }
        r.done()?;
        Ok(agent)
    }

    /// Saves atomically: an interrupted save leaves the previous file at `path` whole.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        codec::write_atomic(path, &self.to_bytes())
    }

    pub fn load(path: &std::path::Path, simd: Simd) -> Result<Self> {
        let bytes = std::fs::read(path)
            .map_err(|e| Error::Io(format!("cannot read {}: {e}", path.display())))?;
        Self::from_bytes(&bytes, simd)
    }
}
