//! Tests of the generic replaying learner's options past the paper: the step sizes' schedule,
//! the target critic, the actor's share of the replays, weight decay and the mean's penalty.
use super::critic::Target;
use super::tests::{known_ratios, qac, setup, Setup, ACT, OBS};
use super::*;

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
