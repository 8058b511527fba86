use super::*;

#[test]
fn nu_ramps_then_saturates() {
    // the paper's c0 = 30, c1 = 0.3
    let nu = |t| replays_per_step(30, 0.3, t);
    assert_eq!(nu(1), 0);
    assert_eq!(nu(4), 1);
    assert_eq!(nu(30), 9);
    assert_eq!(nu(100), 30);
    assert_eq!(nu(1_000_000), 30);
}

pub(super) const OBS: usize = 3;
pub(super) const ACT: usize = 2;

pub(super) struct Setup {
    pub(super) engine: ReplayEngine,
    pub(super) actor: Mlp,
    pub(super) policy: Gaussian,
    pub(super) estimator: ReplayingBac,
    pub(super) settings: ReplaySettings,
}

/// A database filled by the actor itself, trials of `trial` steps, the last one left open.
pub(super) fn setup(steps: u64, trial: u64, capacity: usize) -> Setup {
    let simd = Simd::detect();
    let mut rng = Rng::new(21, 0);
    let actor = Mlp::new(OBS, 6, ACT, &mut rng).unwrap();
    let mut critic = Mlp::new(OBS, 7, 1, &mut rng).unwrap();
    for p in critic.params.iter_mut() {
        *p += 0.5 * rng.normal(); // a critic that is not zero, so d has some shape
    }
    let policy = Gaussian { sigma: 0.5 };
    let mut db = Database::new(capacity, OBS, ACT).unwrap();
    let mut s: Vec<f64> = (0..OBS).map(|_| rng.normal()).collect();
    let mut fwd = Forward::default();
    for t in 0..steps {
        actor.forward(simd, &s, &mut fwd);
        let mut a = [0.0; ACT];
        let logp = policy.sample(&fwd.y, &mut rng, &mut a);
        let next: Vec<f64> = (0..OBS).map(|_| rng.normal()).collect();
        let end = if t % trial == trial - 1 {
            End::Terminal
        } else {
            End::Continues
        };
        db.push(&s, &a, logp, rng.normal(), &next, end);
        s = if end == End::Terminal {
            (0..OBS).map(|_| rng.normal()).collect()
        } else {
            next
        };
    }
    Setup {
        engine: ReplayEngine::new(db),
        actor,
        policy,
        estimator: ReplayingBac::new(critic, 0.97, 0.0),
        settings: paper_settings(0.95, 0.8, 1e6),
    }
}

/// Mean and standard error of SUM from tuple i over `n` draws of K ~ Geom(rho).
fn monte_carlo<E: Estimator>(
    s: &mut Setup,
    estimator: &mut E,
    i: u64,
    n: usize,
    stats: &mut ReplayStats,
) -> (f64, f64) {
    let mut rng = Rng::new(99, i);
    let (mut mean, mut sq) = (0.0, 0.0);
    for _ in 0..n {
        let k = rng.geometric(s.settings.rho);
        let (actor, policy, settings) = (&s.actor, &s.policy, &s.settings);
        let x = s.engine.replayed_sum(
            Simd::detect(),
            actor,
            policy,
            estimator,
            settings,
            i,
            k,
            stats,
        );
        mean += x;
        sq += x * x;
    }
    mean /= n as f64;
    (
        mean,
        ((sq / n as f64 - mean * mean).max(0.0) / n as f64).sqrt(),
    )
}

fn td(s: &mut Setup, t: u64) -> f64 {
    let v = |x: &[f64]| {
        let mut f = Forward::default();
        s.estimator.critic.net.forward(Simd::detect(), x, &mut f);
        f.y[0]
    };
    let db = &s.engine.db;
    let v_next = if db.end(t) == End::Terminal {
        0.0
    } else {
        v(db.next_state(t))
    };
    db.reward(t) + s.estimator.critic.gamma * v_next - v(db.state(t))
}

#[test]
fn expected_sum_equals_the_sequential_discounted_sum() {
    // With the policy unchanged since the data was drawn and b large, E_K SUM =
    // sum_{k=0..L} (alpha rho)^k d_{i+k}, L where the trial (or the data) ends.
    let mut s = setup(40, 12, 100);
    for &i in &[0u64, 5, 30, 39] {
        let len = s.engine.db.terms_from(i, u64::MAX);
        let ar = s.settings.alpha * s.settings.rho;
        let exact: f64 = (0..len)
            .map(|k| ar.powi(k as i32) * td(&mut s, i + k as u64))
            .sum();
        let mut stats = ReplayStats::default();
        let mut est = s.estimator.clone();
        let (mean, se) = monte_carlo(&mut s, &mut est, i, 200_000, &mut stats);
        assert!(
            (mean - exact).abs() < 4.0 * se + 1e-9 * (1.0 + exact.abs()),
            "i={i}: Monte Carlo {mean} vs exact {exact} (se {se})"
        );
        assert_eq!(stats.capped, 0, "ratios are 1 for an unchanged policy");
    }
}

#[test]
fn products_are_capped_cumulatively_at_b() {
    let mut s = setup(30, 100, 100);
    let simd = Simd::detect();
    // Move the policy away from the behaviour one, so that ratios differ from 1.
    let mut rng = Rng::new(5, 5);
    for p in s.actor.params.iter_mut() {
        *p += 0.03 * rng.normal();
    }
    s.settings.b = 1.05;
    let k = 12u64;
    let mut exercised = 0;
    for i in 0..17u64 {
        let mut stats = ReplayStats::default();
        let got = s.engine.replayed_sum(
            simd,
            &s.actor,
            &s.policy,
            &mut s.estimator,
            &s.settings,
            i,
            k,
            &mut stats,
        );
        // The same sum by hand: the running product of the factors, then the cap.
        let mut product = 1.0;
        let mut want = 0.0;
        let mut capped = 0;
        for j in 0..=k {
            let t = i + j;
            let mut f = Forward::default();
            s.actor.forward(simd, s.engine.db.state(t), &mut f);
            let ratio = (s.policy.log_density(s.engine.db.action(t), &f.y)
                - s.engine.db.behaviour_logp(t))
            .exp();
            product *= ratio;
            capped += (product > s.settings.b) as u64;
            want += s.settings.alpha.powi(j as i32) * td(&mut s, t) * product.min(s.settings.b);
        }
        assert_eq!(stats.capped, capped, "i={i}");
        assert!(
            (got - want).abs() < 1e-9 * (1.0 + want.abs()),
            "i={i}: {got} vs {want}"
        );
        exercised += (capped > 0 && capped < k + 1) as u32;
    }
    assert!(
        exercised > 0,
        "no case exercised the cap: change the perturbation"
    );
}

/// A state-action critic over the same database, and its SARSA difference at t.
pub(super) fn qac(s: &Setup) -> ReplayingQac {
    let mut rng = Rng::new(23, 0);
    let mut critic = Mlp::new(OBS + ACT, 7, 1, &mut rng).unwrap();
    for p in critic.params.iter_mut() {
        *p += 0.5 * rng.normal();
    }
    ReplayingQac::new(critic, s.estimator.critic.gamma, 0.0)
}

fn sarsa_td(s: &Setup, q: &ReplayingQac, t: u64) -> f64 {
    let value = |x: &[f64], a: &[f64]| {
        let mut f = Forward::default();
        q.critic
            .net
            .forward(Simd::detect(), &[x, a].concat(), &mut f);
        f.y[0]
    };
    let db = &s.engine.db;
    let q_next = if db.end(t) == End::Terminal {
        0.0
    } else {
        value(db.state(t + 1), db.action(t + 1))
    };
    db.reward(t) + q.critic.gamma * q_next - value(db.state(t), db.action(t))
}

#[test]
fn chi_one_expected_sum_and_products_to_k_plus_one() {
    let mut s = setup(40, 12, 100);
    let mut q = qac(&s);
    let simd = Simd::detect();
    // Unchanged policy: E_K SUM = sum_{k<L} (alpha rho)^k z_k, L by the chi = 1 rule.
    for &i in &[0u64, 5, 11, 30, 38, 39] {
        let len = s.engine.db.terms_with_next_action_from(i, u64::MAX);
        let ar = s.settings.alpha * s.settings.rho;
        let exact: f64 = (0..len)
            .map(|k| ar.powi(k as i32) * sarsa_td(&s, &q, i + k as u64))
            .sum();
        let mut stats = ReplayStats::default();
        let (mean, se) = monte_carlo(&mut s, &mut q, i, 100_000, &mut stats);
        assert!(
            (mean - exact).abs() < 4.0 * se + 1e-9 * (1.0 + exact.abs()),
            "i={i}"
        );
    }
    // A changed policy: term k weighs z_k by the product of ratios up to k + 1.
    let mut rng = Rng::new(5, 6);
    for p in s.actor.params.iter_mut() {
        *p += 0.03 * rng.normal();
    }
    s.settings.b = 1e6;
    let (i, k) = (2u64, 6u64);
    let mut stats = ReplayStats::default();
    let got = s.engine.replayed_sum(
        simd,
        &s.actor,
        &s.policy,
        &mut q,
        &s.settings,
        i,
        k,
        &mut stats,
    );
    let ratio = |t: u64| {
        let mut f = Forward::default();
        s.actor.forward(simd, s.engine.db.state(t), &mut f);
        (s.policy.log_density(s.engine.db.action(t), &f.y[..ACT]) - s.engine.db.behaviour_logp(t))
            .exp()
    };
    let want: f64 = (0..=k)
        .map(|j| {
            let product: f64 = (0..=j + 1).map(|m| ratio(i + m)).product();
            s.settings.alpha.powi(j as i32) * sarsa_td(&s, &q, i + j) * product
        })
        .sum();
    assert!(
        (got - want).abs() < 1e-9 * (1.0 + want.abs()),
        "{got} vs {want}"
    );
}

/// The engine's settings (alpha, rho, b) with the actor's step 0 and every setting of ours off.
fn paper_settings(alpha: f64, rho: f64, b: f64) -> ReplaySettings {
    ReplaySettings {
        alpha,
        rho,
        b,
        beta_theta: 0.0,
        step_halflife: 0.0,
        step_decay_start: 0.0,
        actor_share: 1.0,
        weight_decay: 0.0,
        weight_decay_start: 0.0,
        mean_penalty: 0.0,
        mean_bound: 30.0,
    }
}

/// A database whose density ratios are known: the actor's output layer is zero, so
/// mu(s) = 0 and each tuple's behaviour log-density is set to give ratio e^{ln_ratio[t]}.
/// Trials: a terminal tuple at 3, a truncated one at 6, the newest (11) inside a trial.
pub(super) fn known_ratios() -> (ReplayEngine, Mlp, Gaussian, ReplaySettings) {
    let ln_ratio = [0.5, 0.5, -0.2, 0.1, 0.7, 0.7, 0.7, 0.0, 0.3, 0.2, 0.1, 0.1];
    let mut rng = Rng::new(3, 0);
    let actor = Mlp::new(OBS, 4, ACT, &mut rng).unwrap();
    let policy = Gaussian { sigma: 0.7 };
    let mut db = Database::new(100, OBS, ACT).unwrap();
    for (t, ln_r) in ln_ratio.iter().enumerate() {
        let s: Vec<f64> = (0..OBS).map(|_| rng.normal()).collect();
        let a: Vec<f64> = (0..ACT).map(|_| rng.normal()).collect();
        let end = match t {
            3 => End::Terminal,
            6 => End::Truncated,
            _ => End::Continues,
        };
        let logp = policy.log_density(&a, &[0.0; ACT]) - ln_r;
        db.push(&s, &a, logp, 1.0, &s, end);
    }
    let settings = paper_settings(0.9, 0.5, 0.95f64.exp()); // products above e^0.95 are capped
    (ReplayEngine::new(db), actor, policy, settings)
}

/// Replays (i, K) one by one; each case's expected statistics are added to `want`.
fn replay_cases<E: Estimator>(estimator: &mut E, cases: &[(u64, u64, ReplayStats)]) {
    let (mut engine, actor, policy, settings) = known_ratios();
    let (mut got, mut want) = (ReplayStats::default(), ReplayStats::default());
    for &(i, k, ref case) in cases {
        let mut one = ReplayStats::default();
        let simd = Simd::detect();
        engine.replayed_sum(simd, &actor, &policy, estimator, &settings, i, k, &mut one);
        let close = (one.ln_product_last - case.ln_product_last).abs() < 1e-12;
        let one_exact = ReplayStats {
            ln_product_last: case.ln_product_last,
            abs_z: case.abs_z,
            ..one
        };
        assert!(close, "i={i} K={k}: ln product {}", one.ln_product_last);
        assert_eq!(one_exact, *case, "i={i} K={k}");
        for (g, w) in [(&mut got, &one), (&mut want, case)] {
            g.replays += w.replays;
            g.capped_replays += w.capped_replays;
            g.first_capped_k += w.first_capped_k;
            g.age += w.age;
            g.stopped_at_trial_end += w.stopped_at_trial_end;
            g.stopped_at_newest += w.stopped_at_newest;
        }
    }
    // Totals add up over a learn call's replays.
    assert_eq!(
        (
            got.replays,
            got.age,
            got.stopped_at_trial_end,
            got.stopped_at_newest
        ),
        (
            want.replays,
            want.age,
            want.stopped_at_trial_end,
            want.stopped_at_newest
        )
    );
}

/// The statistics of one replay from tuple `i` (newest 11) with `k` drawn.
#[allow(clippy::too_many_arguments)]
fn one(
    i: u64,
    k: u64,
    terms: u64,
    capped: u64,
    first_capped: Option<u64>,
    ln_last: f64,
    stopped: Option<End>,
) -> (u64, u64, ReplayStats) {
    let stats = ReplayStats {
        replays: 1,
        k_drawn: k,
        terms,
        capped,
        abs_z: 0.0,
        ln_product_last: ln_last,
        capped_replays: first_capped.is_some() as u64,
        first_capped_k: first_capped.unwrap_or(0),
        age: 11 - i,
        stopped_at_trial_end: matches!(stopped, Some(End::Terminal | End::Truncated)) as u64,
        stopped_at_newest: (stopped == Some(End::Continues)) as u64,
    };
    (i, k, stats)
}

#[test]
fn statistics_count_products_caps_ages_and_early_stops() {
    // chi = 0: term k weighs by the product of the ratios of i..=i+k.
    let mut rng = Rng::new(4, 0);
    let mut bac = ReplayingBac::new(Mlp::new(OBS, 3, 1, &mut rng).unwrap(), 0.9, 0.0);
    replay_cases(
        &mut bac,
        &[
            // 0..=3 then the terminal tuple: products e^{0.5, 1.0, 0.8, 0.9}
            one(0, 5, 4, 1, Some(1), 0.9, Some(End::Terminal)),
            // 4..=6 then the truncated tuple: e^{0.7, 1.4, 2.1}
            one(4, 10, 3, 2, Some(1), 2.1, Some(End::Truncated)),
            // the whole K = 1: e^{0.0, 0.3}
            one(7, 1, 2, 0, None, 0.3, None),
            // 9..=11, the newest: e^{0.2, 0.3, 0.4}
            one(9, 8, 3, 0, None, 0.4, Some(End::Continues)),
            one(11, 0, 1, 0, None, 0.1, None),
        ],
    );
    // chi = 1: term k weighs by the product up to i+k+1; a truncated tuple and the newest
    // have no next action and end the sum before them.
    let mut qac = ReplayingQac::new(Mlp::new(OBS + ACT, 3, 1, &mut rng).unwrap(), 0.9, 0.0);
    replay_cases(
        &mut qac,
        &[
            // 0..=3, terminal: weights e^{1.0, 0.8, 0.9, 0.9} (no next action after 3)
            one(0, 5, 4, 1, Some(0), 0.9, Some(End::Terminal)),
            // 4, 5, then 6 is cut: e^{1.4, 2.1}
            one(4, 10, 2, 2, Some(0), 2.1, Some(End::Truncated)),
            one(6, 0, 0, 0, None, 0.0, Some(End::Truncated)),
            // 7, 8 with a_9 known: e^{0.3, 0.5}
            one(7, 1, 2, 0, None, 0.5, None),
            // 9, 10; 11 is the newest: e^{0.3, 0.4}
            one(9, 8, 2, 0, None, 0.4, Some(End::Continues)),
            one(11, 0, 0, 0, None, 0.0, Some(End::Continues)),
        ],
    );
}

#[test]
fn a_replay_never_crosses_a_trial_or_reads_past_the_newest_tuple() {
    let mut s = setup(50, 7, 20); // ring wrapped: holds 30..49
    let simd = Simd::detect();
    let mut rng = Rng::new(1, 2);
    let mut stats = ReplayStats::default();
    for _ in 0..2000 {
        let i = s.engine.db.oldest() + rng.below(s.engine.db.len() as u64);
        let k = rng.geometric(0.9);
        s.engine.replayed_sum(
            simd,
            &s.actor,
            &s.policy,
            &mut s.estimator,
            &s.settings,
            i,
            k,
            &mut stats,
        );
        let w = &s.engine.window;
        let last = i + w.len as u64 - 1;
        assert!(last <= s.engine.db.newest());
        assert!(w.len as u64 <= k + 1);
        for t in i..last {
            assert_eq!(
                s.engine.db.end(t),
                End::Continues,
                "crossed the end of a trial"
            );
        }
        // stopped early only at an end or at the newest tuple
        if (w.len as u64) < k + 1 {
            assert!(s.engine.db.end(last) != End::Continues || last == s.engine.db.newest());
        }
        assert_eq!(&w.states[w.len * OBS..], s.engine.db.next_state(last));
    }
}
