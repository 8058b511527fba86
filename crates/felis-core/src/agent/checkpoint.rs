//! An agent's checkpoint, in [`crate::codec`]'s records: everything needed to continue exactly.
//!
//! Format 2, field by field: the algorithm's name, obs_dim, act_dim, the seed; the settings as
//! name/value pairs (a count, then each name and value); t, the trials; the exploration and
//! replay generators' states; the action in flight and the state the next `act` should start
//! from (each behind a flag); then the learner's own record ([`crate::learner::Learner::write`]).
//! Settings go by name, so that a setting added later does not shift the fields after it: one
//! the file lacks takes its default, one this build does not know is refused.
use super::{Agent, Pending};
use crate::algorithms::Algorithm;
use crate::codec::{Reader, Writer};
use crate::error::{Error, Result};
use crate::kernels::Simd;
use crate::learner::Learner;
use crate::rng::Rng;
use crate::settings::{self, Settings};

/// More settings than any algorithm could have: a count past it is corruption.
const MAX_SETTINGS: usize = 1_000;

/// The agent's checkpoint, with its `learner` and `replay_rng` (the agent's own inline; those
/// the learner thread has in the asynchronous mode).
pub fn encode(agent: &Agent, learner: &dyn Learner, replay_rng: &Rng) -> Result<Vec<u8>> {
    let pairs: Vec<(&str, f64)> = agent.settings.iter().map(|(s, v)| (s.name, v)).collect();
    encode_with_settings(agent, learner, replay_rng, &pairs)
}

fn encode_with_settings(
    agent: &Agent,
    learner: &dyn Learner,
    replay_rng: &Rng,
    settings: &[(&str, f64)],
) -> Result<Vec<u8>> {
    let mut w = Writer::new();
    w.str(agent.algorithm().name());
    w.u64(agent.obs_dim as u64);
    w.u64(agent.act_dim as u64);
    w.u64(agent.seed);
    w.u64(settings.len() as u64);
    for &(name, value) in settings {
        w.str(name);
        w.f64(value);
    }
    w.u64(agent.steps);
    w.u64(agent.trials);
    for rng in [&agent.act_rng, replay_rng] {
        for word in rng.state() {
            w.u64(word);
        }
    }
    w.bool(agent.pending.is_some());
    if let Some(p) = &agent.pending {
        w.f64s(&p.state);
        w.f64s(&p.action);
        w.f64(p.logp);
    }
    w.bool(agent.expected_state.is_some());
    if let Some(s) = &agent.expected_state {
        w.f64s(s);
    }
    learner.write(&mut w);
    w.finish()
}

fn corrupt(e: Error) -> Error {
    crate::codec::corrupt(&e.to_string())
}

/// The settings of `algorithm` as the checkpoint names them.
fn read_settings(r: &mut Reader, algorithm: Algorithm) -> Result<Settings> {
    let n = r.size(MAX_SETTINGS, "the number of settings")?;
    let mut s = Settings::paper(algorithm);
    let mut seen: Vec<String> = Vec::with_capacity(n);
    for _ in 0..n {
        let (name, value) = (r.str()?, r.f64()?);
        if settings::setting(&name).is_none() {
            return Err(Error::Checkpoint(format!(
                "the checkpoint has a setting '{name}' that this felis does not know: it was written by another version of felis; load it with that version"
            )));
        }
        if seen.contains(&name) {
            return Err(corrupt(Error::Setting(format!("'{name}' is listed twice"))));
        }
        s.set(&name, value).map_err(corrupt)?;
        seen.push(name);
    }
    Ok(s)
}

pub fn decode(bytes: &[u8], simd: Simd) -> Result<Agent> {
    let mut r = Reader::open(bytes)?;
    let algorithm = Algorithm::parse(&r.str()?).map_err(corrupt)?;
    let (obs_dim, act_dim, seed) = (r.usize()?, r.usize()?, r.u64()?);
    let settings = read_settings(&mut r, algorithm)?;
    // Sizes the memory cannot hold stay a memory error: the file may be sound (but not sizes
    // of more parameters than it holds).
    let stored = Some(r.remaining());
    let built = Agent::build(settings, obs_dim, act_dim, seed, simd, stored);
    let mut agent = built.map_err(|e| match e {
        Error::Memory(_) | Error::Checkpoint(_) => e,
        other => corrupt(other),
    })?;
    agent.steps = r.u64()?;
    agent.trials = r.u64()?;
    let mut rng = || -> Result<Rng> {
        let s = [r.u64()?, r.u64()?, r.u64()?, r.u64()?];
        Rng::from_state(s).ok_or_else(|| Error::Checkpoint("corrupt felis checkpoint (rng)".into()))
    };
    agent.act_rng = rng()?;
    agent.replay_rng = rng()?;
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
    let steps = agent.steps;
    agent.learner.read(&mut r, steps)?;
    r.done()?;
    // This felis never writes a diverged agent; an earlier one could have.
    if !agent.learner.is_finite(simd) {
        return Err(Error::Checkpoint(
            "the checkpoint holds a diverged agent (parameters that are not finite): it cannot continue; use an earlier checkpoint".into(),
        ));
    }
    Ok(agent)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::FORMAT_VERSION;

    fn agent(name: &str) -> Agent {
        let mut s = Settings::paper(Algorithm::parse(name).unwrap());
        s.set("actor_hidden", 3.0).unwrap();
        if s.get("database_size").is_some() {
            s.set("database_size", 8.0).unwrap();
        }
        let mut a = Agent::new(s, 2, 1, 7, Simd::baseline()).unwrap();
        let mut state = vec![0.1, -0.2];
        for t in 0..12 {
            a.act(&state, true).unwrap();
            let next: Vec<f64> = state.iter().map(|x| x + 0.1).collect();
            a.observe(0.5, &next, false, t == 4).unwrap();
            a.learn(None, None).unwrap();
            state = next;
        }
        a.act(&state, true).unwrap(); // an action in flight
        a
    }

    #[test]
    fn every_algorithm_round_trips_exactly() {
        for algorithm in Algorithm::all() {
            let a = agent(algorithm.name());
            let bytes = a.to_bytes().unwrap();
            let b = Agent::from_bytes(&bytes, Simd::baseline()).unwrap();
            assert_eq!(b.to_bytes().unwrap(), bytes, "{algorithm}");
            assert_eq!(b.settings(), a.settings());
        }
    }

    /// A checkpoint of `agent("bac")` whose settings' record is `pairs`.
    fn with_settings(pairs: &[(&str, f64)]) -> Vec<u8> {
        let a = agent("bac");
        encode_with_settings(&a, &*a.learner, &a.replay_rng, pairs).unwrap()
    }

    #[test]
    fn settings_are_read_by_name() {
        // Another order, and a setting left out (it takes its default).
        let bytes = with_settings(&[("gamma", 0.5), ("actor_hidden", 3.0)]);
        let b = Agent::from_bytes(&bytes, Simd::baseline()).unwrap();
        assert_eq!(b.settings().get("gamma"), Some(0.5));
        assert_eq!(b.settings().get("lambda"), Some(0.9));

        let unknown = with_settings(&[("actor_hidden", 3.0), ("zeta", 0.005)]);
        let err = Agent::from_bytes(&unknown, Simd::baseline()).unwrap_err();
        assert!(
            matches!(&err, Error::Checkpoint(m) if m.contains("'zeta'") && m.contains("does not know")),
            "{err}"
        );
        let foreign = with_settings(&[("actor_hidden", 3.0), ("rho", 0.5)]);
        let err = Agent::from_bytes(&foreign, Simd::baseline()).unwrap_err();
        assert!(err.to_string().contains("not a setting of bac"), "{err}");
        let twice = with_settings(&[("actor_hidden", 3.0), ("actor_hidden", 3.0)]);
        let err = Agent::from_bytes(&twice, Simd::baseline()).unwrap_err();
        assert!(err.to_string().contains("twice"), "{err}");
    }

    /// The small agents of the format-2 fixtures: every algorithm at these sizes.
    fn fixture_agent(name: &str) -> Agent {
        let mut s = Settings::paper(Algorithm::parse(name).unwrap());
        let sizes = [
            ("actor_hidden", 4.0),
            ("critic_hidden", 5.0),
            ("database_size", 64.0),
            ("c0", 4.0),
            ("hidden_layers", 1.0),
            ("batch_size", 8.0),
            ("learning_starts", 50.0),
        ];
        for (key, value) in sizes {
            if s.get(key).is_some() {
                s.set(key, value).unwrap();
            }
        }
        Agent::new(s, 3, 2, 11, Simd::baseline()).unwrap()
    }

    /// Steps `from..to` of the fixtures' made-up task: states follow t alone, the reward
    /// follows the action, trials end at a terminal state every 37 steps and a time limit every
    /// 53, and the agent learns after each step. Returns the actions taken.
    fn drive(a: &mut Agent, from: u64, to: u64) -> Vec<f64> {
        let state = |t: u64| -> Vec<f64> {
            let x = t as f64;
            vec![(0.1 * x).sin(), (0.3 * x).cos(), (0.05 * x).sin() * 2.0]
        };
        let mut actions = Vec::new();
        for t in from..to {
            let s = state(t);
            let action = a.act(&s, true).unwrap();
            let reward = -(action[0] - s[0]).powi(2) - 0.1 * (action[1] - s[1]).abs();
            let (terminal, truncated) = (t % 37 == 36, t % 53 == 52);
            a.observe(reward, &state(t + 1), terminal, truncated && !terminal)
                .unwrap();
            a.learn(None, None).unwrap();
            actions.extend(action);
        }
        actions
    }

    /// `tests/data/<name>-format2-<step>.ckpt`.
    fn format2_fixture(name: &str, step: u64) -> Vec<u8> {
        let path = format!(
            "{}/tests/data/{name}-format2-{step}.ckpt",
            env!("CARGO_MANIFEST_DIR")
        );
        std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
    }

    /// The mean actions at two states, and the arctan-perceptron actor's and critic's
    /// parameters where the learner has them.
    fn learned(a: &Agent) -> Vec<f64> {
        let mut a = a.clone();
        let mut mu = a.act(&[0.3, -0.2, 1.0], false).unwrap();
        mu.extend(a.act(&[-1.0, 0.5, 0.0], false).unwrap());
        let actor = a.gaussian_actor().map(|(mlp, _)| &mlp.params[..]);
        let critic = a.critic().map(|mlp| &mlp.params[..]);
        [&mu[..], actor.unwrap_or(&[]), critic.unwrap_or(&[])].concat()
    }

    #[test]
    fn a_format_2_checkpoint_resumes_the_run_it_was_taken_from() {
        // Written by felis at the last commit of format 2 (the paper's settings, no target
        // critic, constant steps) with `Simd::baseline()`: `fixture_agent(name)` driven over
        // steps 0..300 gave <name>-format2-300.ckpt, and on over 300..600
        // <name>-format2-600.ckpt. This build, resuming the first, must end where that build
        // ended: the default learners are bit for bit what they were. The files were written
        // on x86-64; elsewhere libm and the portable kernels round differently, so there the
        // test checks that they load, resume and learn, not that both runs end alike.
        // sac's matrix products have since moved to the `gemm` crate, whose sums run in
        // another order: its bits are not that build's either (that a sac checkpoint resumes
        // bit for bit within one build, `sac::learner`'s tests check).
        for algorithm in Algorithm::all() {
            let name = algorithm.name();
            let same_bits = cfg!(target_arch = "x86_64") && name != "sac";
            let (at_300, at_600) = (format2_fixture(name, 300), format2_fixture(name, 600));
            assert_eq!(&at_300[8..12], &2u32.to_le_bytes(), "{name}");
            let mut resumed = Agent::from_bytes(&at_300, Simd::baseline()).unwrap();
            assert_eq!(
                (resumed.steps, resumed.settings()),
                (300, fixture_agent(name).settings())
            );
            drive(&mut resumed, 300, 600);
            let mut then = Agent::from_bytes(&at_600, Simd::baseline()).unwrap();
            assert_eq!((then.steps, then.trials), (600, resumed.trials), "{name}");
            let start = Agent::from_bytes(&at_300, Simd::baseline()).unwrap();
            assert_ne!(learned(&start), learned(&resumed), "{name} learned");
            if !same_bits {
                continue;
            }
            assert_eq!(learned(&resumed), learned(&then), "{name}");
            // The rest (database, random streams, optimiser state) shows in how both go on; the
            // bytes differ only by what format 3 added (a format-2 file counts no replays).
            let (a, b) = (drive(&mut resumed, 600, 700), drive(&mut then, 600, 700));
            assert_eq!(a, b, "{name}");
            assert_eq!(learned(&resumed), learned(&then), "{name}");
            if !algorithm.replays() || name == "sac" {
                assert_eq!(
                    resumed.to_bytes().unwrap(),
                    then.to_bytes().unwrap(),
                    "{name}"
                );
            }
        }
    }

    /// `tests/data/<name>-format4-<step>.ckpt`.
    fn format4_fixture(name: &str, step: u64) -> Vec<u8> {
        let path = format!(
            "{}/tests/data/{name}-format4-{step}.ckpt",
            env!("CARGO_MANIFEST_DIR")
        );
        std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
    }

    #[test]
    fn a_format_4_sac_checkpoint_resumes_and_format_5_drops_its_settings_block() {
        // Written by felis at the last commit of format 4 with `Simd::baseline()`:
        // `fixture_agent("sac")` (for crossq with batch_norm 1 and adam_beta1 0.5) driven over
        // steps 0..300 gave <name>-format4-300.ckpt, and on over 300..600 <name>-format4-600.ckpt.
        // Their SAC records still hold the settings by position; format 5 takes them from the
        // agent's, by name.
        use crate::sac::adapter::SacLearner;
        for name in ["sac", "crossq"] {
            let (at_300, at_600) = (format4_fixture(name, 300), format4_fixture(name, 600));
            assert_eq!(&at_300[8..12], &4u32.to_le_bytes(), "{name}");
            let mut resumed = Agent::from_bytes(&at_300, Simd::baseline()).unwrap();
            assert_eq!(resumed.steps, 300, "{name}");
            assert_eq!(
                resumed.settings().get("batch_norm"),
                Some((name == "crossq") as u8 as f64)
            );
            drive(&mut resumed, 300, 600);
            let then = Agent::from_bytes(&at_600, Simd::baseline()).unwrap();
            let start = Agent::from_bytes(&at_300, Simd::baseline()).unwrap();
            assert_ne!(learned(&start), learned(&resumed), "{name} learned");
            let now = then.to_bytes().unwrap();
            assert_eq!(&now[8..12], &FORMAT_VERSION.to_le_bytes());
            if cfg!(target_arch = "x86_64") {
                // This build resumes where the build of format 4 ended.
                assert_eq!(learned(&resumed), learned(&then), "{name}");
                assert_eq!(resumed.to_bytes().unwrap(), now, "{name}");
            }
            // The same agent in format 5 is its format-4 record less the settings block.
            let settings = SacLearner::settings_of(then.settings(), then.act_dim);
            let block = |with: bool| {
                let mut w = crate::codec::Writer::new();
                if with {
                    settings.encode_positional(&mut w);
                }
                w.finish().unwrap().len()
            };
            // The file's own list of settings (this felis may have added some since).
            let mut r = Reader::open(&at_600).unwrap();
            r.str().unwrap();
            for _ in 0..3 {
                r.u64().unwrap(); // obs_dim, act_dim, the seed
            }
            let n = r.size(MAX_SETTINGS, "settings").unwrap();
            let names: Vec<String> = (0..n)
                .map(|_| (r.str().unwrap(), r.f64().unwrap()).0)
                .collect();
            let pairs: Vec<(&str, f64)> = names
                .iter()
                .map(|k| (k.as_str(), then.settings().value(k)))
                .collect();
            let same_list =
                encode_with_settings(&then, &*then.learner, &then.replay_rng, &pairs).unwrap();
            assert_eq!(
                at_600.len() - same_list.len(),
                block(true) - block(false),
                "{name}"
            );
            assert_eq!(
                Agent::from_bytes(&now, Simd::baseline())
                    .unwrap()
                    .to_bytes()
                    .unwrap(),
                now
            );

            // A format-4 record whose settings are not the agent's is refused, as before.
            let gamma = at_300
                .windows(5)
                .position(|w| w == b"gamma")
                .expect("gamma by name")
                + 5;
            let mut other = at_300.clone();
            other[gamma..gamma + 8].copy_from_slice(&0.5f64.to_le_bytes());
            let body = other.len() - 8;
            let sum = crate::codec::fnv1a(&other[..body]);
            other[body..].copy_from_slice(&sum.to_le_bytes());
            let err = Agent::from_bytes(&other, Simd::baseline()).unwrap_err();
            assert!(
                matches!(&err, Error::Checkpoint(m) if m.contains("differ from the agent's") && m.contains("use an earlier checkpoint")),
                "{name}: {err}"
            );
        }
    }

    #[test]
    fn a_checkpoint_of_the_first_format_is_refused_with_what_to_do() {
        // Written by felis at the last commit of format 1 (settings by position), with
        // actor_hidden 3, critic_hidden 4, database_size 8, c0 2, after five steps.
        for bytes in [
            &include_bytes!("../../tests/data/replaying-bac-format1.ckpt")[..],
            &include_bytes!("../../tests/data/bac-format1.ckpt")[..],
        ] {
            assert_eq!(&bytes[8..12], &1u32.to_le_bytes());
            let err = Agent::from_bytes(bytes, Simd::baseline()).unwrap_err();
            let Error::Checkpoint(m) = &err else {
                panic!("{err:?}")
            };
            assert!(m.contains("format 1") && m.contains(&format!("format {FORMAT_VERSION}")));
            assert!(
                m.contains("by position") && m.contains("load it with"),
                "{m}"
            );
        }
    }
}
