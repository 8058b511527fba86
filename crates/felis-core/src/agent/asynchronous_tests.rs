//! The asynchronous mode: the learners' snapshots act as the learners do, bit for bit; an agent
//! that waits for its learner thread after each step is the inline agent bit for bit; `act`
//! never sees a policy in the middle of an update; the thread's errors surface.
use super::*;
use crate::codec::{Reader, Writer};
use crate::learner::ActingPolicy;
use std::time::{Duration, Instant};

/// Small agents of every learner in the registry, and SAC's CrossQ and DroQ options.
fn small(name: &str, extra: &[(&str, f64)]) -> Agent {
    let mut s = Settings::paper(Algorithm::parse(name).unwrap());
    let sizes = [
        ("actor_hidden", 6.0),
        ("critic_hidden", 7.0),
        ("database_size", 64.0),
        ("c0", 3.0),
        ("hidden_layers", 1.0),
        ("batch_size", 8.0),
        ("learning_starts", 20.0),
    ];
    for (key, value) in sizes.iter().chain(extra) {
        if s.get(key).is_some() {
            s.set(key, *value).unwrap();
        }
    }
    Agent::new(s, 3, 2, 5, Simd::detect()).unwrap()
}

fn every_learner() -> Vec<(String, Agent)> {
    let mut agents: Vec<(String, Agent)> = Algorithm::all()
        .map(|a| (a.name().to_string(), small(a.name(), &[])))
        .collect();
    agents.push(("crossq".into(), small("sac", &[("batch_norm", 1.0)])));
    let droq = [("dropout", 0.01), ("layer_norm", 1.0)];
    agents.push(("droq".into(), small("sac", &droq)));
    agents
}

fn state(t: u64) -> Vec<f64> {
    let x = t as f64;
    vec![(0.1 * x).sin(), (0.3 * x).cos(), (0.05 * x).sin() * 2.0]
}

/// Steps `from..to` of a made-up task (trials end at a terminal state every 37 steps, at a time
/// limit every 53, and the next trial starts elsewhere every 41), learning after each step
/// (inline) or waiting for the learner thread (asynchronous). Returns the actions taken.
fn drive(a: &mut Agent, from: u64, to: u64) -> Vec<f64> {
    let mut actions = Vec::new();
    for t in from..to {
        let s = if t % 41 == 40 {
            state(t + 1000)
        } else {
            state(t)
        };
        let action = a.act(&s, true).unwrap();
        let reward = -(action[0] - s[0]).powi(2) - 0.1 * (action[1] - s[1]).abs();
        let (terminal, truncated) = (t % 37 == 36, t % 53 == 52);
        a.observe(reward, &state(t + 1), terminal, truncated && !terminal)
            .unwrap();
        if a.asynchronous() {
            assert!(a.catch_up(Some(Instant::now() + Duration::from_secs(10))));
        } else {
            a.learn(None, None).unwrap();
        }
        actions.extend(action);
    }
    actions
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn every_learners_snapshot_acts_as_the_learner_bit_for_bit() {
    for (name, mut agent) in every_learner() {
        // SAC before learning_starts (uniform draws), then past it; the others learning.
        for until in [5, 80] {
            let from = agent.steps();
            drive(&mut agent, from, until);
            let simd = agent.simd;
            let snapshot = agent.learner.acting_policy();
            for t in 0..5 {
                let s = state(100 + 7 * t);
                let mu = agent.learner.mean_action(simd, &s).to_vec();
                let mu_snapshot = snapshot.mean_action(simd, &s);
                assert_eq!(bits(&mu), bits(&mu_snapshot), "{name} at {until}");
                let mut theirs = agent.act_rng.clone();
                let mut ours = match agent.learner.exploration_stream() {
                    Some(own) => own.clone(),
                    None => theirs.clone(),
                };
                let (mut a, mut b) = (vec![0.0; 2], vec![0.0; 2]);
                let logp = agent.learner.sample(&s, &mu, &mut theirs, &mut a);
                let steps = agent.steps();
                let logp_snapshot = snapshot.sample(&s, &mu_snapshot, steps, &mut ours, &mut b);
                assert_eq!(bits(&a), bits(&b), "{name} at {until}");
                assert_eq!(logp.to_bits(), logp_snapshot.to_bits(), "{name}");
                // Both drew as much from their stream.
                let drawn = agent.learner.exploration_stream().cloned();
                assert_eq!(drawn.unwrap_or(theirs), ours, "{name}");
            }
            // A snapshot is not changed by the learner's later updates.
            let s = state(3);
            let before = snapshot.mean_action(simd, &s);
            let from = agent.steps();
            drive(&mut agent, from, from + 30);
            assert_eq!(
                bits(&before),
                bits(&snapshot.mean_action(simd, &s)),
                "{name}"
            );
            let now = agent.learner.mean_action(simd, &s).to_vec();
            if until == 80 && name != "bac" {
                assert_ne!(bits(&before), bits(&now), "{name} learned");
            }
        }
    }
}

#[test]
fn an_agent_that_waits_for_its_learner_is_the_inline_agent_bit_for_bit() {
    // Waiting after each step for the thread to catch up, the asynchronous mode does the
    // inline mode's updates in its order, acting from the policy they left: the same run.
    for (name, mut inline) in every_learner() {
        drive(&mut inline, 0, 30);
        let mut other = inline.clone();
        other.start_learning().unwrap();
        assert!(other.asynchronous() && other.gaussian_actor().is_none());
        let (a, b) = (drive(&mut inline, 30, 150), drive(&mut other, 30, 150));
        assert_eq!(bits(&a), bits(&b), "{name}");
        let progress = other.learning_progress().unwrap();
        assert_eq!(progress.received, 120, "{name}");
        assert_eq!(progress.done, progress.due, "{name}");
        assert!(name == "bac" || progress.done > 0, "{name}");
        // A checkpoint in the asynchronous mode is the inline agent's, and loads as one.
        let bytes = inline.to_bytes().unwrap();
        assert_eq!(other.to_bytes().unwrap(), bytes, "{name}");
        let loaded = Agent::from_bytes(&bytes, Simd::detect()).unwrap();
        assert_eq!(loaded.to_bytes().unwrap(), bytes, "{name}");
        assert_eq!(other.database_len(), inline.database_len());
        assert_eq!(
            other.clone().to_bytes().unwrap(),
            bytes,
            "{name}: an inline clone"
        );
        // Stopped, it is that inline agent, and goes on as it does.
        assert_eq!(other.stop_learning().unwrap(), progress, "{name}");
        assert!(!other.asynchronous());
        assert_eq!(other.to_bytes().unwrap(), bytes, "{name}");
        let (a, b) = (drive(&mut inline, 150, 170), drive(&mut other, 150, 170));
        assert_eq!(bits(&a), bits(&b), "{name}");
        // An exploring act in flight goes into the checkpoint, and comes back with the mode.
        other.start_learning().unwrap();
        other.act(&state(170), true).unwrap();
        inline.act(&state(170), true).unwrap();
        assert_eq!(other.to_bytes().unwrap(), inline.to_bytes().unwrap());
        other.stop_learning().unwrap();
        assert_eq!(other.to_bytes().unwrap(), inline.to_bytes().unwrap());
    }
}

/// A learner for the tests of the hand-over: `params` all equal to the updates done, written
/// one by one in each update; after `fail_at` updates one is refused (`diverge`: its parameters
/// are left NaN).
#[derive(Clone, Debug)]
struct Versioned {
    params: Vec<f64>,
    updates: u64,
    fail_at: Option<(u64, bool)>,
    out: Vec<f64>,
}

impl Versioned {
    fn agent(n: usize, fail_at: Option<(u64, bool)>) -> Agent {
        let mut a = small("replaying-bac", &[]);
        a.learner = Box::new(Versioned {
            params: vec![0.0; n],
            updates: 0,
            fail_at,
            out: vec![0.0; 2],
        });
        a
    }
}

/// The lowest and the highest of the parameters.
#[derive(Debug)]
struct VersionedPolicy(Vec<f64>);

impl ActingPolicy for VersionedPolicy {
    fn mean_action(&self, _: Simd, _: &[f64]) -> Vec<f64> {
        let low = self.0.iter().copied().fold(f64::INFINITY, f64::min);
        vec![
            low,
            self.0.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ]
    }
    fn sample(&self, _: &[f64], mean: &[f64], _: u64, _: &mut Rng, action: &mut [f64]) -> f64 {
        action.copy_from_slice(mean);
        0.0
    }
    fn is_finite(&self, _: Simd) -> bool {
        self.0.iter().all(|x| x.is_finite())
    }
}

impl Learner for Versioned {
    fn mean_action(&mut self, simd: Simd, state: &[f64]) -> &[f64] {
        self.out = self.acting_policy().mean_action(simd, state);
        &self.out
    }
    fn sample(&mut self, _: &[f64], mean: &[f64], _: &mut Rng, action: &mut [f64]) -> f64 {
        action.copy_from_slice(mean);
        0.0
    }
    fn acting_policy(&self) -> Box<dyn ActingPolicy> {
        Box::new(VersionedPolicy(self.params.clone()))
    }
    fn observe(&mut self, _: Simd, _: &Transition) {}
    fn cut_trial(&mut self) {}
    fn replays_due(&self, _: u64) -> u64 {
        2
    }
    fn learn(
        &mut self,
        _: Simd,
        n: u64,
        _: Option<Instant>,
        _: &mut Rng,
        stats: &mut ReplayStats,
    ) -> Result<()> {
        for _ in 0..n {
            if let Some((at, diverge)) = self.fail_at {
                if self.updates == at {
                    if diverge {
                        self.params.fill(f64::NAN);
                    }
                    return Err(Error::Diverged("an update refused".into()));
                }
            }
            self.updates += 1;
            for p in self.params.iter_mut() {
                *p = self.updates as f64;
            }
            stats.replays += 1;
        }
        Ok(())
    }
    fn gaussian_actor(&self) -> Option<(&Mlp, &Gaussian)> {
        None
    }
    fn value(&self, _: Simd, _: &[f64]) -> Option<f64> {
        None
    }
    fn n_parameters(&self) -> usize {
        self.params.len()
    }
    fn is_finite(&self, _: Simd) -> bool {
        self.params.iter().all(|x| x.is_finite())
    }
    fn database_len(&self) -> usize {
        1
    }
    fn write(&self, w: &mut Writer) {
        w.u64(self.updates);
    }
    fn read(&mut self, r: &mut Reader, _: u64) -> Result<()> {
        self.updates = r.u64()?;
        Ok(())
    }
    fn clone_box(&self) -> Box<dyn Learner> {
        Box::new(self.clone())
    }
}

#[test]
fn act_sees_only_whole_published_policies_while_the_thread_updates() {
    let start = Instant::now();
    let mut agent = Versioned::agent(4096, None);
    agent.start_learning().unwrap();
    let (mut last, mut versions, mut replays) = (0.0, 0, 0);
    for t in 0..20_000 {
        let a = agent.act(&state(t), true).unwrap();
        assert!(a.iter().all(|x| x.is_finite()));
        assert_eq!(a[0], a[1], "a policy of two versions at step {t}");
        assert!(
            a[0] >= last,
            "an older policy after a newer one at step {t}"
        );
        let age = agent.policy_age().unwrap();
        assert_eq!(age.updates as f64, a[0], "the policy's own count");
        versions += (a[0] > last) as u64;
        last = a[0];
        agent.observe(0.0, &state(t + 1), false, false).unwrap();
        if t % 1000 == 0 {
            replays += agent.learn(None, None).unwrap().replays;
        }
    }
    assert!(versions > 10, "act saw {versions} versions");
    let progress = agent.learning_progress().unwrap();
    assert!(progress.done <= progress.due && progress.due <= 2 * 20_000);
    replays += agent.learn(None, None).unwrap().replays;
    let stopped = agent.stop_learning().unwrap();
    assert!(stopped.done >= progress.done && stopped.received == 20_000);
    replays += agent.learn(None, Some(Instant::now())).unwrap().replays;
    assert!(replays <= stopped.done && replays >= progress.done.min(1));
    assert_eq!(
        updates_of(&*agent.learner),
        stopped.done,
        "the learner came back"
    );
    assert!(
        start.elapsed() < Duration::from_secs(20),
        "{:?}",
        start.elapsed()
    );
}

/// The updates of a [`Versioned`] learner, from its record.
fn updates_of(learner: &dyn Learner) -> u64 {
    let mut w = Writer::new();
    learner.write(&mut w);
    let bytes = w.finish().unwrap();
    Reader::open(&bytes).unwrap().u64().unwrap()
}

#[test]
fn a_refused_update_surfaces_at_the_next_call_and_leaves_the_agent_sound() {
    let mut agent = Versioned::agent(16, Some((5, false)));
    agent.start_learning().unwrap();
    let mut surfaced = None;
    for t in 0..100 {
        let acted = agent.act(&state(t), true);
        let result = acted.and_then(|_| agent.observe(0.0, &state(t + 1), false, false));
        if let Err(e) = result {
            surfaced = Some((t, e));
            break;
        }
        agent.catch_up(Some(Instant::now() + Duration::from_secs(5)));
    }
    let (t, e) = surfaced.expect("the error surfaced");
    assert!(
        matches!(&e, Error::Diverged(m) if m.contains("refused")),
        "{e}"
    );
    assert!(t <= 4, "surfaced at step {t}");
    // Inline now, as an inline agent after a refused step: sound, it acts, learns and saves.
    assert!(!agent.asynchronous() && !agent.diverged());
    assert!(agent.to_bytes().is_ok());
    if agent.pending.is_none() {
        agent.act(&state(200), true).unwrap();
    }
    agent.observe(0.0, &state(201), false, false).unwrap();
    assert!(agent.learn(None, None).is_err(), "the refused update again");
    agent.start_learning().unwrap();
    assert!(agent.asynchronous());
}

#[test]
fn a_divergence_on_the_thread_surfaces_and_the_agent_is_diverged() {
    for call in ["act", "observe", "learn", "stop", "to_bytes"] {
        let mut agent = Versioned::agent(16, Some((3, true)));
        agent.start_learning().unwrap();
        for t in 0..2 {
            agent.act(&state(t), true).unwrap();
            agent.observe(0.0, &state(t + 1), false, false).unwrap();
        }
        assert!(!agent.catch_up(Some(Instant::now() + Duration::from_secs(5))));
        let err = match call {
            "act" => agent.act(&state(2), true).map(|_| ()),
            "observe" => {
                agent.pending = Some(Pending {
                    state: state(2),
                    action: vec![0.0; 2],
                    logp: 0.0,
                });
                agent.observe(0.0, &state(3), false, false)
            }
            "learn" => agent.learn(None, None).map(|_| ()),
            "stop" => agent.stop_learning().map(|_| ()),
            _ => agent.to_bytes().map(|_| ()),
        }
        .unwrap_err();
        assert!(matches!(err, Error::Diverged(_)), "{call}: {err}");
        if call == "to_bytes" {
            // A read returns the kept error; the next call that can change the mode stops it.
            assert!(agent.asynchronous());
            assert!(agent.learn(None, None).is_err());
        }
        assert!(!agent.asynchronous() && agent.diverged(), "{call}");
        assert!(agent.to_bytes().is_err() && agent.start_learning().is_err());
    }
}

#[test]
fn a_dropped_agent_stops_its_thread_and_a_restart_goes_on() {
    let mut agent = small("sac", &[]);
    drive(&mut agent, 0, 30);
    agent.start_learning().unwrap();
    agent.start_learning().unwrap(); // already running: nothing happens
    for t in 30..60 {
        agent.act(&state(t), true).unwrap();
        agent.observe(-1.0, &state(t + 1), false, false).unwrap();
    }
    let copy = agent.clone();
    assert!(!copy.asynchronous() && copy.steps() == 60);
    drop(agent); // joins the thread
    let mut again = copy;
    again.start_learning().unwrap();
    drive(&mut again, 60, 70);
    assert!(again.stop_learning().unwrap().done > 0);
}
