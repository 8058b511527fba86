//! Per-kernel timings at the paper's sizes, a whole replay's, and what `learn`'s slicing costs:
//! `cargo bench -p felis-core --bench kernels [-- slicing]` (prints JSON lines; with `slicing`,
//! only the slicing's).
use felis_core::internals::{
    atan_slice, hidden_layer, learn_in_slices, linear_layer, Forward, Mlp, Rng,
};
use felis_core::{peak_gflops, Agent, Algorithm, Settings, Simd};
use std::hint::black_box;
use std::time::{Duration, Instant};

#[path = "common/timing.rs"]
mod timing;

/// Five rounds per timing (these kernels take microseconds).
fn time_ns(f: impl FnMut(), reps: u32) -> f64 {
    timing::time_ns(f, reps, 5)
}

fn main() {
    slicing_bench();
    if std::env::args().any(|a| a == "slicing") {
        return;
    }
    replay_bench();
    let mut rng = Rng::new(0, 0);
    for simd in Simd::available() {
        for &(h, n_out, batch) in &[(80usize, 6usize, 10usize), (160, 1, 11)] {
            let net = Mlp::new(31, h, n_out, &mut rng).unwrap();
            let x: Vec<f64> = (0..31 * batch).map(|_| rng.normal()).collect();
            let mut f = Forward::default();
            net.forward(simd, &x, &mut f);
            let (mut z, mut a) = (f.z.clone(), f.a.clone());
            let hidden_ns = time_ns(
                || hidden_layer(simd, &net.params, 31, h, black_box(&x), &mut z, &mut a),
                20_000,
            );
            // A whole forward pass: the hidden layer, then the output layer's dot products.
            let mut f2 = Forward::default();
            let forward_ns = time_ns(|| net.forward(simd, black_box(&x), &mut f2), 20_000);
            let zc = z.clone();
            let atan_ns = time_ns(|| atan_slice(simd, black_box(&zc), &mut a), 20_000);
            let mut net2 = net.clone();
            let mut g = Vec::new();
            let delta = vec![1e-9; n_out];
            let grad_ns = time_ns(
                || net2.step_along_gradient(simd, black_box(&x[..31]), &f, 0, &delta, 1e-9, &mut g),
                20_000,
            );
            let macs = (32 * h * batch) as f64;
            println!(
                "{{\"kernels\":\"{}\",\"hidden\":{h},\"batch\":{batch},\"hidden_layer_ns\":{hidden_ns:.0},\"hidden_gflops\":{:.2},\"forward_ns\":{forward_ns:.0},\"atan_ns_per_value\":{:.3},\"gradient_step_ns\":{grad_ns:.0}}}",
                simd.name(),
                2.0 * macs / hidden_ns,
                atan_ns / (h * batch) as f64
            );
        }
        // The first layer's rate against the batch size (a replay's K + 1 or K + 2 states):
        // the register blocks split a batch, and some splits used to fall off a cliff.
        for h in [80usize, 160] {
            let net = Mlp::new(31, h, 1, &mut rng).unwrap();
            let rates: Vec<String> = (1..=26usize)
                .map(|batch| {
                    let x: Vec<f64> = (0..31 * batch).map(|_| rng.normal()).collect();
                    let mut z = vec![0.0; h * batch];
                    let w = &net.params;
                    let ns = time_ns(
                        || linear_layer(simd, w, 31, h, black_box(&x), &mut z),
                        2_000,
                    );
                    format!("{:.1}", 2.0 * (32 * h * batch) as f64 / ns)
                })
                .collect();
            println!(
                "{{\"kernels\":\"{}\",\"hidden\":{h},\"linear_layer_gflops_by_batch_1_to_26\":[{}]}}",
                simd.name(),
                rates.join(",")
            );
        }
        println!(
            "{{\"kernels\":\"{}\",\"peak_gflops\":{:.2}}}",
            simd.name(),
            peak_gflops(simd)
        );
    }
}

/// Replaying BAC with the paper's networks (c0 = 30) on a database of `n_db` random transitions
/// of 31-value states and 6-value actions, filled by 30,000 steps.
fn filled_agent(simd: Simd, n_db: usize, rng: &mut Rng) -> Agent {
    let mut settings = Settings::paper(Algorithm::parse("replaying-bac").unwrap());
    settings.set("database_size", n_db as f64).unwrap();
    let mut agent = Agent::new(settings, 31, 6, 0, simd).unwrap();
    let mut s: Vec<f64> = (0..31).map(|_| 0.5 * rng.normal()).collect();
    for t in 0..30_000u64 {
        agent.act(&s, true).unwrap();
        let next: Vec<f64> = (0..31).map(|_| 0.5 * rng.normal()).collect();
        agent
            .observe(rng.normal(), &next, false, t % 500 == 499)
            .unwrap();
        s = next;
    }
    agent
}

/// A whole replay at the paper's sizes, on a database of random transitions.
fn replay_bench() {
    let mut rng = Rng::new(1, 0);
    for (simd, n_db) in Simd::available()
        .into_iter()
        .map(|s| (s, 30_000))
        .chain([(Simd::detect(), 1_000)])
    {
        let agent = filled_agent(simd, n_db, &mut rng);
        let n = 20_000;
        let mut best = f64::INFINITY;
        let mut terms = 0.0;
        for _ in 0..3 {
            let mut a = agent.clone();
            let t = Instant::now();
            let st = a.learn(Some(n), None).unwrap();
            best = best.min(t.elapsed().as_nanos() as f64 / n as f64);
            terms = st.terms as f64 / st.replays as f64;
        }
        println!(
            "{{\"kernels\":\"{}\",\"database_size\":{n_db},\"replay_ns\":{best:.0},\"mean_terms\":{terms:.2}}}",
            simd.name()
        );
    }
}

/// What `learn`'s slicing costs: microseconds per replay of the same replays learned in one
/// call of the learner (the baseline: no deadline, so no clock read), in `learn`'s 50 ms slices,
/// and in shorter ones (sliced, the learner reads the clock before each replay, and each slice's
/// end checks the parameters are finite and polls). The modes take turns in each of seven
/// rounds, the best round of each counted; the ratios are to the baseline.
fn slicing_bench() {
    let simd = Simd::detect();
    let agent = filled_agent(simd, 30_000, &mut Rng::new(1, 0));
    let n = 20_000;
    let slices = [
        ("unsliced", None),
        ("50ms", Some(Duration::from_millis(50))),
        ("1ms", Some(Duration::from_millis(1))),
        ("100us", Some(Duration::from_micros(100))),
        ("10us", Some(Duration::from_micros(10))),
    ];
    let mut best = [f64::INFINITY; 5];
    let mut stats = [None; 5];
    for _ in 0..7 {
        for (i, &(_, slice)) in slices.iter().enumerate() {
            let mut a = agent.clone();
            let t = Instant::now();
            let st = learn_in_slices(&mut a, Some(n), None, slice).unwrap();
            best[i] = best[i].min(t.elapsed().as_secs_f64() * 1e6 / n as f64);
            stats[i] = Some(st);
        }
    }
    // Slicing changes when the learner stops, never what it replays.
    assert!(stats.iter().all(|s| *s == stats[0]), "{stats:?}");
    let fields: Vec<String> = slices
        .iter()
        .zip(best)
        .map(|(&(name, slice), us)| match slice {
            None => format!("\"us_per_replay_{name}\":{us:.3}"),
            Some(_) => format!(
                "\"us_per_replay_{name}\":{us:.3},\"ratio_{name}\":{:.4}",
                us / best[0]
            ),
        })
        .collect();
    println!(
        "{{\"learn_slicing\":\"replaying-bac\",\"kernels\":\"{}\",\"database_size\":30000,\"replays\":{n},{}}}",
        simd.name(),
        fields.join(",")
    );
}
