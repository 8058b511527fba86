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

const OBS: usize = 3;
const ACT: usize = 2;

struct Setup {
    engine: ReplayEngine,
    actor: Mlp,
    policy: Gaussian,
    estimator: ReplayingBac,
    settings: ReplaySettings,
}

/// A database filled by the actor itself, trials of `trial` steps, the last one left open.
fn setup(steps: u64, trial: u64, capacity: usize) -> Setup {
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
fn qac(s: &Setup) -> ReplayingQac {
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
fn known_ratios() -> (ReplayEngine, Mlp, Gaussian, ReplaySettings) {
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

/// A replaying learner of `algorithm` with small networks, its settings changed as
/// `changes` say, large steps (so that one replay's change is well above rounding), and 40
/// transitions of a made-up task in its database.
fn filled<E: Estimator>(algorithm: &str, changes: &[(&str, f64)]) -> Replaying<E> {
    let mut s = Settings::paper(crate::algorithms::Algorithm::parse(algorithm).unwrap());
    let sizes = [
        ("actor_hidden", 5.0),
        ("critic_hidden", 6.0),
        ("sigma", 0.5),
    ];
    let steps = [("beta_theta", 1e-2), ("beta_v", 1e-2)];
    for &(key, value) in sizes.iter().chain(&steps).chain(changes) {
        if s.get(key).is_some() {
            s.set(key, value).unwrap();
        }
    }
    let mut init = Rng::new(8, 0);
    let mut learner = Replaying::<E>::new(&mut Build {
        obs_dim: OBS,
        act_dim: ACT,
        settings: &s,
        init: &mut init,
        stored_bytes: None,
    })
    .unwrap();
    let mut rng = Rng::new(8, 1);
    let mut state: Vec<f64> = (0..OBS).map(|_| rng.normal()).collect();
    for t in 0..40 {
        let mean = learner.mean_action(Simd::detect(), &state).to_vec();
        let mut action = [0.0; ACT];
        let logp = learner.sample(&state, &mean, &mut rng, &mut action);
        let next: Vec<f64> = (0..OBS).map(|_| rng.normal()).collect();
        let end = if t % 13 == 12 {
            End::Terminal
        } else {
            End::Continues
        };
        learner.observe(
            Simd::detect(),
            &Transition {
                state: &state,
                action: &action,
                logp,
                reward: rng.normal(),
                next_state: &next,
                end,
            },
        );
        state = next;
    }
    learner
}

/// The learned parameters, actor then critic.
fn parameters<E: Estimator>(l: &Replaying<E>) -> Vec<f64> {
    let critic = l.estimator.critic().map_or(&[][..], |c| &c.net.params[..]);
    [&l.actor.mlp.params[..], critic].concat()
}

/// What one replay from `l` (with the replay stream `rng`) changes in each parameter.
fn one_replay_change<E: Estimator>(l: &Replaying<E>, rng: &Rng) -> Vec<f64> {
    let mut after = l.clone();
    after
        .learn(
            Simd::detect(),
            1,
            None,
            &mut rng.clone(),
            &mut ReplayStats::default(),
        )
        .unwrap();
    let (p, q) = (parameters(l), parameters(&after));
    q.iter().zip(&p).map(|(q, p)| q - p).collect()
}

#[test]
fn the_step_factor_is_harmonic_in_the_replays_and_1_without_a_halflife() {
    let mut s = known_ratios().3;
    assert_eq!(s.step_factor(0), 1.0);
    assert_eq!(s.step_factor(u64::MAX), 1.0);
    s.step_halflife = 100.0;
    let factors: Vec<f64> = [0, 100, 300, 900].map(|n| s.step_factor(n)).into();
    assert_eq!(factors, [1.0, 0.5, 0.25, 0.1]);
    // With n0 the first n0 replays keep the constant step; the decrease is then shifted.
    s.step_decay_start = 1000.0;
    let factors: Vec<f64> = [0, 999, 1000, 1100, 1300].map(|n| s.step_factor(n)).into();
    assert_eq!(factors, [1.0, 1.0, 1.0, 0.5, 0.25]);
}

fn steps_shrink_as_h_over_h_plus_n<E: Estimator>(algorithm: &str) {
    // The same learner, the same draws, after n replays: with H the replay's change of
    // every parameter is H / (H + n) times the constant-step one.
    let (h, n) = (250.0, 750u64);
    let mut warm = filled::<E>(algorithm, &[]);
    let mut rng = Rng::new(3, 3);
    warm.learn(
        Simd::detect(),
        20,
        None,
        &mut rng,
        &mut ReplayStats::default(),
    )
    .unwrap(); // a critic that is not 0
    let constant = one_replay_change(&warm, &rng);
    let mut decaying = warm.clone();
    decaying.settings.step_halflife = h;
    decaying.replays = n;
    let decayed = one_replay_change(&decaying, &rng);
    let moved = constant.iter().filter(|d| d.abs() > 1e-9).count();
    assert!(
        moved > constant.len() / 4,
        "{algorithm}: {moved} parameters moved"
    );
    for (j, (c, d)) in constant.iter().zip(&decayed).enumerate() {
        let want = c * h / (h + n as f64);
        assert!(
            (d - want).abs() <= 1e-9 * c.abs() + 1e-15,
            "{algorithm} parameter {j}: {d} vs {want} ({c} at constant steps)"
        );
    }
    // At n = 0 the first step is the constant one, bit for bit.
    decaying.replays = 0;
    assert_eq!(one_replay_change(&decaying, &rng), constant, "{algorithm}");
}

#[test]
fn steps_shrink_as_h_over_h_plus_n_for_every_replaying_learner() {
    steps_shrink_as_h_over_h_plus_n::<ReplayingBac>("replaying-bac");
    steps_shrink_as_h_over_h_plus_n::<ReplayingQac>("replaying-qac");
    steps_shrink_as_h_over_h_plus_n::<Olpomdp>("olpomdp");
}

#[test]
fn the_replays_done_count_every_replay_and_travel_in_the_record() {
    let mut l = filled::<ReplayingBac>("replaying-bac", &[("step_halflife", 30.0)]);
    let mut rng = Rng::new(4, 4);
    l.learn(
        Simd::detect(),
        7,
        None,
        &mut rng,
        &mut ReplayStats::default(),
    )
    .unwrap();
    l.learn(
        Simd::detect(),
        5,
        None,
        &mut rng,
        &mut ReplayStats::default(),
    )
    .unwrap();
    assert_eq!(l.replays, 12);
    let mut w = Writer::new();
    l.write(&mut w);
    let bytes = w.finish().unwrap();
    let mut back = filled::<ReplayingBac>("replaying-bac", &[("step_halflife", 30.0)]);
    back.read(&mut Reader::open(&bytes).unwrap(), 40).unwrap();
    assert_eq!(back.replays, 12);
    assert_eq!(parameters(&back), parameters(&l));
}

#[test]
fn the_target_follows_the_polyak_formula_and_is_the_critic_at_tau_1() {
    let mut rng = Rng::new(1, 0);
    let mut critic = Mlp::new(2, 3, 1, &mut rng).unwrap();
    assert!(Target::of(&critic, 1.0).unwrap().net.is_none());
    let mut target = Target::of(&critic, 0.25).unwrap();
    let copy = target.net.as_ref().unwrap();
    assert_eq!((&copy.params[..], copy.n_hidden), (&critic.params[..], 3));
    // Values exact in binary: target 1, critic 5, tau 1/4.
    critic.params.fill(5.0);
    target.net.as_mut().unwrap().params.fill(1.0);
    for want in [2.0, 2.75, 3.3125] {
        target.follow(&critic);
        let net = target.net.as_ref().unwrap();
        assert!(net.params.iter().all(|&p| p == want), "{want}");
    }
    target.reset(&critic);
    assert_eq!(&target.net.unwrap().params[..], &critic.params[..]);
}

/// SUM from tuple i with K = k by hand, the critic `v` at s_i and the target `vt` at the
/// states after it (Replaying BAC, b large).
fn sum_by_hand(s: &Setup, v: &Mlp, vt: &Mlp, i: u64, k: u64) -> f64 {
    let simd = Simd::detect();
    let value = |net: &Mlp, x: &[f64]| {
        let mut f = Forward::default();
        net.forward(simd, x, &mut f);
        f.y[0]
    };
    let db = &s.engine.db;
    let (mut product, mut sum) = (1.0, 0.0);
    for j in 0..db.terms_from(i, k) as u64 {
        let t = i + j;
        let mut f = Forward::default();
        s.actor.forward(simd, db.state(t), &mut f);
        product *= (s.policy.log_density(db.action(t), &f.y) - db.behaviour_logp(t)).exp();
        let v_next = match db.end(t) {
            End::Terminal => 0.0,
            _ => value(vt, db.next_state(t)),
        };
        let v_t = value(if j == 0 { v } else { vt }, db.state(t));
        let d = db.reward(t) + s.estimator.critic.gamma * v_next - v_t;
        sum += s.settings.alpha.powi(j as i32) * d * product;
    }
    sum
}

#[test]
fn sums_bootstrap_from_the_target_and_correct_the_critics_own_value() {
    let mut s = setup(40, 12, 100);
    let simd = Simd::detect();
    let critic = s.estimator.critic.net.clone();
    let mut moved = s.estimator.clone();
    moved.critic.target = Target::of(&critic, 0.5).unwrap();
    let mut rng = Rng::new(6, 6);
    let target = moved.critic.target.net.as_mut().unwrap();
    for p in target.params.iter_mut() {
        *p += 0.3 * rng.normal();
    }
    let target = target.clone();
    for &(i, k) in &[(0u64, 0u64), (3, 5), (8, 20), (26, 9), (39, 3)] {
        let mut sum = |e: &mut ReplayingBac| {
            let mut stats = ReplayStats::default();
            let (a, p, st) = (&s.actor, &s.policy, &s.settings);
            s.engine.replayed_sum(simd, a, p, e, st, i, k, &mut stats)
        };
        let (plain, targeted) = (sum(&mut s.estimator.clone()), sum(&mut moved));
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9 * (1.0 + b.abs());
        let want = sum_by_hand(&s, &critic, &target, i, k);
        assert!(close(targeted, want), "i={i} K={k}: {targeted} vs {want}");
        let want_plain = sum_by_hand(&s, &critic, &critic, i, k);
        assert!(
            close(plain, want_plain),
            "i={i} K={k}: {plain} vs {want_plain}"
        );
        assert!(
            !close(targeted, plain),
            "i={i} K={k}: the target changed nothing"
        );
    }
}

#[test]
fn a_state_action_critic_bootstraps_from_its_target_too() {
    let mut s = setup(40, 12, 100);
    let simd = Simd::detect();
    let mut q = qac(&s);
    let critic = q.critic.net.clone();
    q.critic.target = Target::of(&critic, 0.5).unwrap();
    let mut rng = Rng::new(7, 7);
    let target = q.critic.target.net.as_mut().unwrap();
    for p in target.params.iter_mut() {
        *p += 0.3 * rng.normal();
    }
    let target = target.clone();
    let value = |net: &Mlp, t: u64| {
        let db = &s.engine.db;
        let mut f = Forward::default();
        net.forward(simd, &[db.state(t), db.action(t)].concat(), &mut f);
        f.y[0]
    };
    // The policy is the behaviour one and b large: the products are 1 up to rounding.
    let (i, k) = (2u64, 6u64);
    let len = s.engine.db.terms_with_next_action_from(i, k) as u64;
    let want: f64 = (0..len)
        .map(|j| {
            let t = i + j;
            let q_next = if s.engine.db.end(t) == End::Terminal {
                0.0
            } else {
                value(&target, t + 1)
            };
            let q_t = value(if j == 0 { &critic } else { &target }, t);
            let d = s.engine.db.reward(t) + q.critic.gamma * q_next - q_t;
            s.settings.alpha.powi(j as i32) * d
        })
        .sum();
    let mut stats = ReplayStats::default();
    let (a, p, st) = (&s.actor, &s.policy, &s.settings);
    let got = s
        .engine
        .replayed_sum(simd, a, p, &mut q, st, i, k, &mut stats);
    assert!(
        (got - want).abs() < 1e-9 * (1.0 + want.abs()),
        "{got} vs {want}"
    );
}

/// The target critic's parameters of a learner with one.
fn target_of(l: &Replaying<ReplayingBac>) -> Vec<f64> {
    l.estimator
        .critic
        .target
        .net
        .as_ref()
        .unwrap()
        .params
        .to_vec()
}

#[test]
fn the_target_lags_once_per_control_step_and_travels_in_the_record() {
    let tau = 0.125;
    let mut l = filled::<ReplayingBac>("replaying-bac", &[("target_tau", tau)]);
    assert!(filled::<ReplayingBac>("replaying-bac", &[])
        .estimator
        .critic
        .target
        .net
        .is_none());
    let mut rng = Rng::new(5, 5);
    let before = target_of(&l);
    l.learn(
        Simd::detect(),
        30,
        None,
        &mut rng,
        &mut ReplayStats::default(),
    )
    .unwrap();
    assert_eq!(
        target_of(&l),
        before,
        "replays move the critic, not its target"
    );
    let critic = l.estimator.critic.net.params.to_vec();
    assert_ne!(critic, before);
    let (state, next) = ([0.1, 0.2, 0.3], [0.3, 0.2, 0.1]);
    let t = Transition {
        state: &state,
        action: &[0.5, -0.5],
        logp: -1.0,
        reward: 1.0,
        next_state: &next,
        end: End::Continues,
    };
    l.observe(Simd::detect(), &t);
    let want: Vec<f64> = (before.iter().zip(&critic))
        .map(|(t, c)| (1.0 - tau) * t + tau * c)
        .collect();
    assert_eq!(target_of(&l), want);
    assert!(
        target_of(&l).iter().zip(&critic).any(|(t, c)| t != c),
        "it lags"
    );
    // The record holds it, and a target that is not finite is divergence.
    let mut w = Writer::new();
    l.write(&mut w);
    let bytes = w.finish().unwrap();
    let mut back = filled::<ReplayingBac>("replaying-bac", &[("target_tau", tau)]);
    back.read(&mut Reader::open(&bytes).unwrap(), 41).unwrap();
    assert_eq!(target_of(&back), target_of(&l));
    assert!(back.is_finite(Simd::detect()));
    back.estimator.critic.target.net.as_mut().unwrap().params[3] = f64::NAN;
    assert!(!back.is_finite(Simd::detect()));
}

#[test]
fn the_actor_steps_on_an_even_share_of_the_replays() {
    let mut s = known_ratios().3;
    assert!((0..1000).all(|n| s.steps_actor(n)));
    s.actor_share = 0.25;
    let which: Vec<u64> = (0..12).filter(|&n| s.steps_actor(n)).collect();
    assert_eq!(which, [3, 7, 11]);
    s.actor_share = 0.3;
    assert_eq!((0..1000).filter(|&n| s.steps_actor(n)).count(), 300);
}

#[test]
fn a_replay_that_skips_the_actor_still_steps_the_critic() {
    let mut l = filled::<ReplayingBac>("replaying-bac", &[("actor_replay_share", 0.5)]);
    let mut rng = Rng::new(2, 2);
    l.learn(
        Simd::detect(),
        10,
        None,
        &mut rng,
        &mut ReplayStats::default(),
    )
    .unwrap(); // a critic that is not 0
    let mut paper = l.clone();
    paper.settings.actor_share = 1.0;
    let n_actor = l.actor.mlp.params.len();
    for n in [10u64, 11] {
        // replay 10 skips the actor (floor(5.5) = floor(5)); replay 11 steps it
        l.replays = n;
        paper.replays = n;
        let (skipped, full) = (one_replay_change(&l, &rng), one_replay_change(&paper, &rng));
        let actor_moved = skipped[..n_actor].iter().any(|&d| d != 0.0);
        assert_eq!(actor_moved, n == 11, "replay {n}");
        assert!(full[..n_actor].iter().any(|&d| d != 0.0));
        assert_eq!(
            skipped[n_actor..],
            full[n_actor..],
            "the critic's step is the same"
        );
        assert!(skipped[n_actor..].iter().any(|&d| d != 0.0));
        if n == 11 {
            assert_eq!(skipped, full);
        }
    }
}

#[test]
fn weight_decay_shrinks_what_a_replay_stepped_by_its_factor() {
    // After the same replay's steps, the decaying learner's parameters are the plain
    // learner's times 1 - lambda_w f: the actor's only where the replay stepped it.
    let lw = 1e-3;
    for (share, n, halflife) in [(1.0, 10u64, 0.0), (0.5, 10, 0.0), (1.0, 30, 10.0)] {
        let changes = [("actor_replay_share", share), ("step_halflife", halflife)];
        let mut plain = filled::<ReplayingBac>("replaying-bac", &changes);
        let mut rng = Rng::new(2, 2);
        plain
            .learn(
                Simd::detect(),
                10,
                None,
                &mut rng,
                &mut ReplayStats::default(),
            )
            .unwrap();
        plain.replays = n;
        let mut decaying = plain.clone();
        decaying.settings.weight_decay = lw;
        let (before, s) = (parameters(&plain), plain.settings);
        let keep = 1.0 - lw * s.step_factor(n);
        plain
            .learn(
                Simd::detect(),
                1,
                None,
                &mut rng.clone(),
                &mut ReplayStats::default(),
            )
            .unwrap();
        decaying
            .learn(
                Simd::detect(),
                1,
                None,
                &mut rng.clone(),
                &mut ReplayStats::default(),
            )
            .unwrap();
        let (p, d) = (parameters(&plain), parameters(&decaying));
        let n_actor = plain.actor.mlp.params.len();
        let actor_keep = if s.steps_actor(n) { keep } else { 1.0 };
        assert_eq!(
            s.steps_actor(n),
            share == 1.0,
            "replay 10 skips the actor at 0.5"
        );
        for (j, (p, d)) in p.iter().zip(&d).enumerate() {
            let k = if j < n_actor { actor_keep } else { keep };
            assert_eq!(*d, p * k, "parameter {j} at share {share}, H {halflife}");
        }
        assert!(
            before.iter().zip(&p).any(|(b, p)| b != p),
            "the replay stepped"
        );
    }
    // With n_w, the first n_w replays are the plain learner's; the decay begins at n_w.
    let changes = [("weight_decay", lw), ("weight_decay_start", 11.0)];
    let mut late = filled::<ReplayingBac>("replaying-bac", &changes);
    let mut plain = late.clone();
    plain.settings.weight_decay = 0.0;
    let mut rng = Rng::new(3, 3);
    late.learn(
        Simd::detect(),
        10,
        None,
        &mut rng.clone(),
        &mut ReplayStats::default(),
    )
    .unwrap();
    plain
        .learn(
            Simd::detect(),
            10,
            None,
            &mut rng,
            &mut ReplayStats::default(),
        )
        .unwrap();
    assert_eq!(
        parameters(&late),
        parameters(&plain),
        "replays 0-9 undecayed"
    );
    let (s, n_actor) = (late.settings, late.actor.mlp.params.len());
    assert_eq!((s.weight_decay_at(10), s.weight_decay_at(11)), (0.0, lw));
    late.learn(
        Simd::detect(),
        1,
        None,
        &mut rng.clone(),
        &mut ReplayStats::default(),
    )
    .unwrap();
    plain
        .learn(
            Simd::detect(),
            1,
            None,
            &mut rng.clone(),
            &mut ReplayStats::default(),
        )
        .unwrap();
    assert_eq!(parameters(&late), parameters(&plain), "replay 10 undecayed");
    late.learn(
        Simd::detect(),
        1,
        None,
        &mut rng.clone(),
        &mut ReplayStats::default(),
    )
    .unwrap();
    plain
        .learn(
            Simd::detect(),
            1,
            None,
            &mut rng.clone(),
            &mut ReplayStats::default(),
        )
        .unwrap();
    let (p, d) = (parameters(&plain), parameters(&late));
    assert!(
        p.iter().zip(&d).all(|(p, d)| *d == p * (1.0 - lw)),
        "replay 11 decays"
    );
    assert!(n_actor > 0 && p.iter().any(|&p| p != 0.0));
    // Over many replays the decaying networks' norms stay smaller than the plain ones'.
    let norm = |l: &Replaying<ReplayingBac>| parameters(l).iter().map(|p| p * p).sum::<f64>();
    let plain = filled::<ReplayingBac>("replaying-bac", &[]);
    let decaying = filled::<ReplayingBac>("replaying-bac", &[("weight_decay", 1e-2)]);
    let (mut a, mut b) = (plain, decaying);
    a.learn(
        Simd::detect(),
        500,
        None,
        &mut Rng::new(4, 4),
        &mut ReplayStats::default(),
    )
    .unwrap();
    b.learn(
        Simd::detect(),
        500,
        None,
        &mut Rng::new(4, 4),
        &mut ReplayStats::default(),
    )
    .unwrap();
    assert!(
        norm(&b) < 0.9 * norm(&a),
        "{} against {}",
        norm(&b),
        norm(&a)
    );
}

#[test]
fn mean_excess_is_the_step_back_to_the_bound() {
    let mut out = [9.0; 4];
    assert!(mean_excess(&[2.5, -0.5, -3.0, 1.0], 1.0, &mut out));
    assert_eq!(out, [-1.5, 0.0, 2.0, 0.0]);
    assert!(!mean_excess(&[0.9, -1.0], 1.0, &mut out[..2]));
    assert_eq!(out[..2], [0.0, 0.0]);
}

#[test]
fn mean_penalty_pulls_a_mean_past_its_bound_back_and_is_idle_within_it() {
    let mut rng = Rng::new(6, 0);
    let probes: Vec<Vec<f64>> = (0..20)
        .map(|_| (0..OBS).map(|_| rng.normal()).collect())
        .collect();
    // How far the means at the probe states are past `bound`, summed.
    let excess = |l: &mut Replaying<ReplayingBac>, bound: f64| -> f64 {
        let mut total = 0.0;
        for s in &probes {
            let mu = l.mean_action(Simd::detect(), s);
            total += mu.iter().map(|m| (m.abs() - bound).max(0.0)).sum::<f64>();
        }
        total
    };
    let learned = |changes: &[(&str, f64)]| {
        let mut l = filled::<ReplayingBac>("replaying-bac", changes);
        l.learn(
            Simd::detect(),
            300,
            None,
            &mut Rng::new(3, 3),
            &mut ReplayStats::default(),
        )
        .unwrap();
        l
    };
    // Within the default bound (30) these means never leave it: not a bit changes.
    let plain = learned(&[]);
    assert!(excess(&mut plain.clone(), 30.0) == 0.0);
    let idle = learned(&[("mean_penalty", 10.0)]);
    assert_eq!(parameters(&idle), parameters(&plain));
    // With a bound below the means' size, the penalty pulls them back toward it.
    let bound = 0.05;
    let mut free = learned(&[("mean_bound", bound)]);
    let mut held = learned(&[("mean_bound", bound), ("mean_penalty", 10.0)]);
    let (past_free, past_held) = (excess(&mut free, bound), excess(&mut held, bound));
    assert!(past_free > 0.0, "the test's means start past the bound");
    assert!(
        past_held < 0.5 * past_free,
        "{past_held} against {past_free}"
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
