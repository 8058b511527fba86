//! Per-kernel timings at the paper's sizes: `cargo bench -p felis-core` (prints JSON lines).
use felis_core::internals::{atan_slice, hidden_layer, linear_layer, Forward, Mlp, Rng};
use felis_core::{peak_gflops, Simd};
use std::hint::black_box;
use std::time::Instant;

#[path = "common/timing.rs"]
mod timing;

/// Five rounds per timing (these kernels take microseconds).
fn time_ns(f: impl FnMut(), reps: u32) -> f64 {
    timing::time_ns(f, reps, 5)
}

fn main() {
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

/// A whole replay at the paper's sizes, on a database of random transitions.
#[allow(dead_code)]
fn replay_bench() {
    use felis_core::{Agent, Algorithm, Settings};
    let mut rng = Rng::new(1, 0);
    for (simd, n_db) in Simd::available()
        .into_iter()
        .map(|s| (s, 30_000))
        .chain([(Simd::detect(), 1_000)])
    {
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
