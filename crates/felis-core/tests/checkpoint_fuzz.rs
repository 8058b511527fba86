//! Crafted and damaged checkpoints whose checksum was recomputed (so that it does not hide the
//! damage): every learner's decoder must refuse them with `Error::Checkpoint` or read exactly
//! what the bytes say, never panic and never ask for memory an edited size made up.
use felis_core::internals::{fnv1a, Rng};
use felis_core::{Agent, Algorithm, Error, Settings, Simd};
use std::panic::{catch_unwind, AssertUnwindSafe};

const OBS: usize = 3;

/// Every learner of the registry at small sizes, and sac's DroQ and CrossQ options.
fn learners() -> Vec<(String, Settings)> {
    let small = [
        ("actor_hidden", 4.0),
        ("critic_hidden", 5.0),
        ("database_size", 16.0),
        ("c0", 2.0),
        ("batch_size", 4.0),
        ("learning_starts", 10.0),
    ];
    let mut out = Vec::new();
    for algorithm in Algorithm::all() {
        let mut s = Settings::paper(algorithm);
        for (key, value) in small {
            if s.get(key).is_some() {
                s.set(key, value).unwrap();
            }
        }
        out.push((algorithm.name().to_string(), s.clone()));
        if algorithm.name() == "sac" {
            let mut droq = s.clone();
            droq.set("dropout", 0.01).unwrap();
            droq.set("layer_norm", 1.0).unwrap();
            out.push(("sac (droq)".into(), droq));
            let mut crossq = s;
            crossq.set("batch_norm", 1.0).unwrap();
            crossq.set("adam_beta1", 0.5).unwrap();
            out.push(("sac (crossq)".into(), crossq));
        }
    }
    out
}

fn state(t: u64) -> Vec<f64> {
    let x = t as f64;
    vec![(0.1 * x).sin(), (0.3 * x).cos(), (0.05 * x).sin() * 2.0]
}

/// A checkpoint of a small agent that has filled (and wrapped) its database, learned, ended
/// trials, and has an action in flight.
fn checkpoint(settings: &Settings) -> Vec<u8> {
    let mut a = Agent::new(settings.clone(), OBS, 2, 5, Simd::baseline()).unwrap();
    for t in 0..40 {
        let action = a.act(&state(t), true).unwrap();
        let reward = -(action[0] - 0.5).powi(2);
        a.observe(reward, &state(t + 1), t % 13 == 12, t % 17 == 16)
            .unwrap();
        a.learn(None, None).unwrap();
    }
    a.act(&state(40), true).unwrap();
    a.to_bytes().unwrap()
}

/// `bytes` with its checksum made consistent again.
fn resealed(mut bytes: Vec<u8>) -> Vec<u8> {
    let body = bytes.len() - 8;
    let sum = fnv1a(&bytes[..body]);
    bytes[body..].copy_from_slice(&sum.to_le_bytes());
    bytes
}

/// What is wrong with decoding `bytes`, if anything: a panic, an error other than
/// `Error::Checkpoint` (a `Memory` one above all), or an agent that is not what the bytes say.
fn fault(bytes: &[u8]) -> Option<String> {
    let decoded = catch_unwind(|| Agent::from_bytes(bytes, Simd::baseline()));
    match decoded {
        Err(_) => Some("the decoder panicked".into()),
        Ok(Err(Error::Checkpoint(m))) if m.contains("checkpoint") => None,
        Ok(Err(e)) => Some(format!("{e:?}")),
        Ok(Ok(agent)) => {
            let again = agent.to_bytes().unwrap_or_default();
            if again != bytes {
                let at = again.iter().zip(bytes).position(|(a, b)| a != b);
                return Some(format!(
                    "accepted, but the agent encodes back to other bytes (from byte {at:?})"
                ));
            }
            let mut agent = agent;
            match catch_unwind(AssertUnwindSafe(|| agent.act(&state(0), false))) {
                Err(_) => Some("accepted, then act panicked".into()),
                Ok(_) => None,
            }
        }
    }
}

/// The header's magic and version stay: edits past them reach the decoders.
const FIRST_FIELD: usize = 12;

#[test]
fn extreme_sizes_in_every_field_are_refused_or_read_exactly() {
    for (name, settings) in learners() {
        let good = checkpoint(&settings);
        assert!(fault(&good).is_none(), "{name}: the intact checkpoint");
        let body = good.len() - 8;
        let mut faults = Vec::new();
        // Every u64 the decoder reads is one of these windows of 8 bytes (the others are parts
        // of names, flags and floats, edited too).
        for at in FIRST_FIELD..=body - 8 {
            let was = u64::from_le_bytes(good[at..at + 8].try_into().unwrap());
            let values = [
                0,
                1,
                1 << 31,
                1 << 32,
                1 << 63,
                u64::MAX,
                was.wrapping_add(1),
                was.wrapping_sub(1),
            ];
            for value in values {
                let mut bad = good.clone();
                bad[at..at + 8].copy_from_slice(&value.to_le_bytes());
                if let Some(f) = fault(&resealed(bad)) {
                    faults.push(format!("byte {at} = {value}: {f}"));
                }
            }
        }
        assert!(
            faults.is_empty(),
            "{name}: {} edits went wrong, the first: {:#?}",
            faults.len(),
            &faults[..faults.len().min(10)]
        );
    }
}

#[test]
fn random_byte_flips_are_refused_or_read_exactly() {
    for (k, (name, settings)) in learners().into_iter().enumerate() {
        let good = checkpoint(&settings);
        let body = good.len() - 8;
        let mut rng = Rng::new(k as u64, 7);
        let mut faults = Vec::new();
        for trial in 0..3000 {
            let mut bad = good.clone();
            for _ in 0..1 + rng.below(3) {
                let at = FIRST_FIELD + rng.below((body - FIRST_FIELD) as u64) as usize;
                bad[at] ^= 1 + rng.below(255) as u8;
            }
            if let Some(f) = fault(&resealed(bad)) {
                faults.push(format!("trial {trial}: {f}"));
            }
        }
        assert!(
            faults.is_empty(),
            "{name}: {} damaged checkpoints went wrong, the first: {:#?}",
            faults.len(),
            &faults[..faults.len().min(10)]
        );
    }
}

#[test]
fn a_sac_header_of_sizes_no_checkpoint_holds_says_to_use_an_earlier_one() {
    let (_, crossq) = learners().pop().unwrap();
    let good = checkpoint(&crossq);
    // After the magic, the version and the algorithm's name "sac" (its length, then its bytes).
    let obs_at = FIRST_FIELD + 8 + 3;
    for (at, value) in [
        (obs_at, 1u64 << 63),
        (obs_at + 8, 1 << 63),
        (obs_at, 1 << 20),
    ] {
        let mut bad = good.clone();
        bad[at..at + 8].copy_from_slice(&value.to_le_bytes());
        match Agent::from_bytes(&resealed(bad), Simd::baseline()) {
            Err(Error::Checkpoint(m)) => assert!(
                m.contains("corrupt") && m.contains("use an earlier checkpoint"),
                "{m}"
            ),
            other => panic!("{value} at byte {at}: {other:?}"),
        }
    }
}
