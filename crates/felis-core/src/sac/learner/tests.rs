use super::*;
use crate::learner::MeanActor;

fn tiny() -> SacSettings {
    SacSettings {
        actor_hidden: vec![8],
        critic_hidden: vec![8, 6],
        batch_size: 5,
        learning_starts: 10,
        buffer_size: 30,
        ..SacSettings::default()
    }
}

/// A learner that acted and observed `n` steps of random transitions (3-d states, 2-d actions,
/// episodes of 7 steps cut by time limits, an occasional terminal state), updating once per
/// step once it can.
fn run(mut sac: Sac, n: usize, data_seed: u64) -> Sac {
    let mut rng = Rng::new(data_seed, 99);
    let mut s: Vec<f64> = (0..3).map(|_| rng.normal()).collect();
    for t in 0..n {
        let a = sac.act(&s, true).unwrap();
        let next: Vec<f64> = (0..3).map(|_| rng.normal()).collect();
        let terminal = t % 11 == 10;
        sac.observe(&s, &a, rng.normal(), &next, terminal, t % 7 == 6)
            .unwrap();
        s = next;
        if sac.can_update() {
            sac.update().unwrap();
        }
    }
    sac
}

fn bytes(sac: &Sac) -> Vec<u8> {
    let mut w = Writer::new();
    sac.encode(&mut w);
    w.finish().unwrap()
}

#[test]
fn soft_target_and_polyak_match_hand_computed_values() {
    // y = 1 + 0.9 (min(2, 3) - 0.5 (-1)) = 1 + 0.9 * 2.5
    assert_eq!(soft_target(1.0, 0.0, 0.9, 2.0, 3.0, 0.5, -1.0), 3.25);
    assert_eq!(soft_target(1.0, 0.0, 0.9, 3.0, 2.0, 0.5, -1.0), 3.25);
    assert_eq!(soft_target(1.0, 1.0, 0.9, 2.0, 3.0, 0.5, -1.0), 1.0);
    let mut target = [0.0f32, 1.0, -2.0];
    polyak(&mut target, &[1.0, 3.0, -2.0], 0.25);
    assert_eq!(target, [0.25, 1.5, -2.0]);
}

#[test]
fn critic_targets_come_from_the_target_critics_and_the_fresh_action() {
    // Targets and critics differ after some updates; y must use the targets.
    let mut sac = run(Sac::new(3, 2, tiny(), 1).unwrap(), 25, 0);
    sac.buffer
        .sample(&mut sac.update_rng.clone(), 20, &mut sac.work.mb);
    let alpha = 0.7f32;
    let before = sac.clone();
    sac.soft_targets(alpha);
    // By hand: a' = tanh(mu + sigma eps) with the same eps, the targets' Q, the formula.
    let mut upd = before.update_rng.clone();
    let mb = &before.work.mb;
    let mut tape = Tape::default();
    let out = before
        .actor
        .forward(&before.phi, &mb.next_obs, 20, None, &mut tape)
        .to_vec();
    let (mut a, mut lp) = (vec![0.0; 40], vec![0.0; 20]);
    let eps: Vec<f32> = (0..40).map(|_| upd.normal() as f32).collect();
    squashed::sample(&out, &eps, 2, &mut a, &mut lp);
    let mut sa = Vec::new();
    concat_rows(&mb.next_obs, 3, &a, 2, &mut sa);
    let q1 = before
        .critic
        .forward(&before.theta_bar[0], &sa, 20, None, &mut tape)
        .to_vec();
    let q2 = before
        .critic
        .forward(&before.theta_bar[1], &sa, 20, None, &mut tape)
        .to_vec();
    assert_ne!(before.theta_bar[0], before.theta[0]);
    for k in 0..20 {
        let want =
            mb.reward[k] + 0.99 * (1.0 - mb.terminal[k]) * (q1[k].min(q2[k]) - alpha * lp[k]);
        assert!(
            (sac.work.y[k] - want).abs() < 1e-5,
            "{k}: {} vs {want}",
            sac.work.y[k]
        );
    }
    assert!(
        mb.terminal.contains(&1.0),
        "the minibatch has a terminal state"
    );
}

/// A forward pass in f64 of one input row through an MLP without LayerNorm or dropout, read
/// from the flat layout [`Mlp`] documents (per layer `W`, `n_in x n_out` input-major, then `b`;
/// ReLU after each hidden layer).
fn mlp_f64(params: &[f32], sizes: &[usize], x: &[f64]) -> Vec<f64> {
    let (mut h, mut at) = (x.to_vec(), 0);
    for (l, pair) in sizes.windows(2).enumerate() {
        let (n_in, n_out) = (pair[0], pair[1]);
        let (w, b) = (&params[at..], &params[at + n_in * n_out..][..n_out]);
        at += n_in * n_out + n_out;
        let mut y: Vec<f64> = b.iter().map(|&v| v as f64).collect();
        for (i, hi) in h.iter().enumerate() {
            for (j, yj) in y.iter_mut().enumerate() {
                *yj += hi * w[i * n_out + j] as f64;
            }
        }
        if l + 2 < sizes.len() {
            y.iter_mut().for_each(|v| *v = v.max(0.0));
        }
        h = y;
    }
    assert_eq!(at, params.len(), "sizes of another network");
    h
}

/// `a = tanh(mu + sigma eps)` and `log pi(a|s) = sum log N(u; mu, sigma) - log(1 - tanh(u)^2)`
/// in f64 from an actor's output row `[mu | log sigma]` (log sigma clamped to [-20, 2]).
fn squashed_f64(out: &[f64], eps: &[f32]) -> (Vec<f64>, f64) {
    let ad = eps.len();
    let (mut a, mut log_pi) = (Vec::new(), 0.0);
    for i in 0..ad {
        let (ls, e) = (out[ad + i].clamp(-20.0, 2.0), eps[i] as f64);
        let u = out[i] + ls.exp() * e;
        a.push(u.tanh());
        let log_normal = -0.5 * e * e - ls - 0.5 * std::f64::consts::TAU.ln();
        log_pi += log_normal - (1.0 - u.tanh().powi(2)).ln();
    }
    (a, log_pi)
}

#[test]
fn updates_match_an_f64_reference_of_the_soft_targets_and_the_temperature_steps() {
    // 3-d states, 2-d actions; actor 3-8-4, critics 5-8-6-1, a minibatch of 32.
    let (actor, critic) = ([3, 8, 4], [5, 8, 6, 1]);
    let b = 32;
    let settings = SacSettings {
        batch_size: b,
        learning_starts: 20,
        alpha_lr: 0.01,
        ..tiny()
    };
    let (gamma, h_bar) = (settings.gamma, -2.0);
    // 19 random steps (one terminal), then a terminal one: the first update is due.
    let mut sac = run(Sac::new(3, 2, settings, 12).unwrap(), 19, 3);
    sac.observe(&[0.3, -0.1, 0.2], &[0.5, -0.5], 1.5, &[1.0; 3], true, false)
        .unwrap();
    // Twin 2 near twin 1 (critics and targets), so that each is the smaller on some rows.
    let mut noise = Rng::new(0, 1);
    for theta in [&mut sac.theta, &mut sac.theta_bar] {
        theta[1] = theta[0]
            .iter()
            .map(|x| x + 0.05 * noise.normal() as f32)
            .collect();
    }
    // Adam on log alpha in f64 (Kingma and Ba's Algorithm 1), from log alpha = ln 1 = 0.
    let (b1, b2, lr) = (0.9f64, 0.999f64, 0.01f64);
    let (mut m, mut v, mut log_alpha) = (0.0, 0.0, 0.0);
    for t in 1..=3 {
        let before = sac.clone();
        let stats = sac.update().unwrap();
        let mb = &sac.work.mb;
        // The update's draws, in order: the minibatch, eps for a' ~ pi(.|s'), eps for the
        // actor's a ~ pi(.|s).
        let mut draws = before.update_rng.clone();
        before
            .buffer
            .sample(&mut draws, b, &mut Minibatch::default());
        let mut eps = || -> Vec<f32> { (0..2 * b).map(|_| draws.normal() as f32).collect() };
        let (eps_next, eps_now) = (eps(), eps());
        let alpha = (before.log_alpha as f64).exp();
        let (mut terminal_rows, mut rows_of_each_twin) = (0, [0, 0]);
        let (mut drop_terminal_err, mut max_twin_err) = (0.0f64, 0.0f64);
        for k in 0..b {
            // y = r + gamma (1 - d) (min(Q_bar_1, Q_bar_2)(s', a') - alpha log pi(a'|s')).
            let s_next: Vec<f64> = mb.next_obs[3 * k..3 * k + 3]
                .iter()
                .map(|&x| x as f64)
                .collect();
            let out = mlp_f64(&before.phi, &actor, &s_next);
            let (a_next, log_pi) = squashed_f64(&out, &eps_next[2 * k..2 * k + 2]);
            let sa: Vec<f64> = s_next.iter().chain(&a_next).copied().collect();
            let q = [0, 1].map(|i| mlp_f64(&before.theta_bar[i], &critic, &sa)[0]);
            let (r, d) = (mb.reward[k] as f64, mb.terminal[k] as f64);
            let soft = |q_next: f64| q_next - alpha * log_pi;
            let want = r + gamma * (1.0 - d) * soft(q[0].min(q[1]));
            let got = sac.work.y[k] as f64;
            assert!(
                (got - want).abs() < 1e-4 * (1.0 + want.abs()),
                "update {t}, row {k}: y {got} vs {want}"
            );
            // What the test would see if the formula lost its (1 - d) or its twin minimum.
            terminal_rows += d as usize;
            rows_of_each_twin[(q[1] < q[0]) as usize] += 1;
            drop_terminal_err =
                drop_terminal_err.max((r + gamma * soft(q[0].min(q[1])) - want).abs());
            max_twin_err =
                max_twin_err.max((r + gamma * (1.0 - d) * soft(q[0].max(q[1])) - want).abs());
        }
        assert!(
            terminal_rows > 0 && rows_of_each_twin[0] > 0 && rows_of_each_twin[1] > 0,
            "update {t}: {terminal_rows} terminal rows, {rows_of_each_twin:?} rows where each twin is the smaller"
        );
        assert!(
            drop_terminal_err > 1e-2 && max_twin_err > 1e-2,
            "{drop_terminal_err} {max_twin_err}"
        );

        // The actor's step: log pi on the states with the second draw, J_pi against the
        // critics as they are after their own step.
        let (mut sum_log_pi, mut j_pi) = (0.0, 0.0);
        for k in 0..b {
            let s: Vec<f64> = mb.obs[3 * k..3 * k + 3].iter().map(|&x| x as f64).collect();
            let (a, log_pi) = squashed_f64(
                &mlp_f64(&before.phi, &actor, &s),
                &eps_now[2 * k..2 * k + 2],
            );
            let sa: Vec<f64> = s.iter().chain(&a).copied().collect();
            let q = [0, 1].map(|i| mlp_f64(&sac.theta[i], &critic, &sa)[0]);
            sum_log_pi += log_pi;
            j_pi += (alpha * log_pi - q[0].min(q[1])) / b as f64;
        }
        let mean_log_pi = sum_log_pi / b as f64;
        let entropy = stats.entropy.unwrap();
        assert!(
            (entropy + mean_log_pi).abs() < 1e-4 * (1.0 + mean_log_pi.abs()),
            "entropy {entropy} vs {}",
            -mean_log_pi
        );
        let loss = stats.actor_loss.unwrap();
        assert!(
            (loss - j_pi).abs() < 1e-4 * (1.0 + j_pi.abs()),
            "J_pi {loss} vs {j_pi}"
        );
        // The temperature: J(alpha) = E[-alpha (log pi + H_bar)] in log alpha, so its
        // gradient is -(mean log pi + H_bar); Adam's step t on it.
        let g = -(mean_log_pi + h_bar);
        m = b1 * m + (1.0 - b1) * g;
        v = b2 * v + (1.0 - b2) * g * g;
        let m_hat = m / (1.0 - b1.powi(t));
        log_alpha -= lr * m_hat / ((v / (1.0 - b2.powi(t))).sqrt() + 1e-8);
        let got = sac.log_alpha as f64;
        assert!(
            (got - log_alpha).abs() < 1e-6,
            "update {t}: log alpha {got} vs {log_alpha}"
        );
        assert!((stats.alpha - log_alpha.exp()).abs() < 1e-6);
    }
}

#[test]
fn temperature_moves_toward_the_target_entropy() {
    for (target, sign) in [(50.0, 1.0f32), (-50.0, -1.0)] {
        let settings = SacSettings {
            target_entropy: Some(target),
            alpha_lr: 0.01,
            ..tiny()
        };
        let mut sac = run(Sac::new(3, 2, settings, 2).unwrap(), 9, 0);
        sac.observe(&[0.1; 3], &[0.2, 0.3], 1.0, &[0.0; 3], false, false)
            .unwrap();
        assert_eq!(sac.updates(), 0);
        let stats = sac.update().unwrap();
        // J(alpha)'s gradient in log alpha is -(mean log pi + H_bar) = entropy - H_bar; Adam's
        // first step moves log alpha by the learning rate against its sign, from ln 1 = 0.
        let entropy = stats.entropy.unwrap() as f32;
        assert_eq!((entropy - target as f32).signum(), -sign);
        assert!(
            (sac.log_alpha - sign * 0.01).abs() < 1e-6,
            "{}",
            sac.log_alpha
        );
        assert!((stats.alpha - (sign as f64 * 0.01).exp()).abs() < 1e-6);
    }
}

/// Central differences of `loss` in each of `params`' first `n` coordinates.
fn relative_error(
    grad: &[f32],
    params: &[f32],
    n: usize,
    mut loss: impl FnMut(&[f32]) -> f64,
) -> f64 {
    let h = 1e-3;
    let (mut diff, mut norm) = (0.0, 0.0);
    for j in 0..n {
        let (mut up, mut down) = (params.to_vec(), params.to_vec());
        up[j] += h;
        down[j] -= h;
        let fd = (loss(&up) - loss(&down)) / (2.0 * h as f64);
        diff += (grad[j] as f64 - fd).powi(2);
        norm += fd * fd;
    }
    (diff / norm).sqrt()
}

#[test]
fn sac_loss_gradients_match_finite_differences() {
    for (layer_norm, dropout) in [(false, 0.0), (true, 0.1)] {
        let settings = SacSettings {
            layer_norm,
            dropout,
            ..tiny()
        };
        let mut sac = run(Sac::new(3, 2, settings, 3).unwrap(), 20, 1);
        // Critic 2 near critic 1, so that each is the smaller on some rows.
        let mut noise = Rng::new(0, 1);
        sac.theta[1] = sac.theta[0]
            .iter()
            .map(|x| x + 0.05 * noise.normal() as f32)
            .collect();
        sac.buffer.sample(&mut sac.update_rng, 16, &mut sac.work.mb);
        sac.soft_targets(0.5);
        let base = sac.clone();

        sac.critic_gradients();
        let n = base.critic.n_params();
        let e = relative_error(&sac.work.q_grad[0], &base.theta[0], n, |p| {
            let mut s = base.clone();
            s.theta[0] = p.to_vec();
            s.critic_gradients().0
        });
        assert!(e < 1e-2, "critic: {e}");

        // alpha = 0.5: the entropy term leads; alpha = 1e-3: the critics' dQ/da leads.
        for alpha in [0.5, 1e-3] {
            let mut sac = base.clone();
            sac.actor_gradients(alpha);
            let n = base.actor.n_params();
            let e = relative_error(&sac.work.pi_grad, &base.phi, n, |p| {
                let mut s = base.clone();
                s.phi = p.to_vec();
                s.actor_gradients(alpha).0 as f64
            });
            let firsts = (0..16)
                .filter(|&k| sac.work.q[0][k] <= sac.work.q[1][k])
                .count();
            assert!(
                (1..16).contains(&firsts),
                "each critic is the smaller on some rows"
            );
            assert!(e < 1e-2, "actor at alpha {alpha}: {e}");
        }
    }
}

#[test]
fn same_seed_same_bits_and_other_seeds_differ() {
    let a = run(Sac::new(3, 2, tiny(), 4).unwrap(), 40, 0);
    let b = run(Sac::new(3, 2, tiny(), 4).unwrap(), 40, 0);
    assert_eq!(bytes(&a), bytes(&b));
    assert_eq!(a.updates(), 31);
    let c = run(Sac::new(3, 2, tiny(), 5).unwrap(), 40, 0);
    assert_ne!(a.phi, c.phi);
}

fn crossq_tiny() -> SacSettings {
    SacSettings {
        batch_norm: true,
        adam_beta1: 0.5,
        actor_every: 3,
        ..tiny()
    }
}

impl Sac {
    /// CrossQ's update up to its targets: a minibatch and its next actions; returns alpha.
    fn crossq_targets(&mut self) -> f32 {
        let batch = self.settings.batch_size;
        self.buffer
            .sample(&mut self.update_rng, batch, &mut self.work.mb);
        self.next_actions();
        self.log_alpha.exp()
    }
}

#[test]
fn crossq_targets_come_from_the_critics_own_joint_pass() {
    let mut sac = run(Sac::new(3, 2, crossq_tiny(), 3).unwrap(), 20, 1);
    assert!(
        sac.theta_bar.iter().all(|t| t.is_empty()),
        "no target critics"
    );
    // 20 steps, updates from step 10: 11 critic passes, and the actor's every 3rd update.
    assert_eq!(sac.updates(), 11);
    assert!(sac.theta_stats.iter().all(|st| st.passes == 11));
    assert_eq!(sac.phi_stats.passes, 3);
    let before = sac.clone();
    let alpha = sac.crossq_targets();
    let (loss, _) = sac.joint_critic_forward(alpha);
    let w = &sac.work;
    let (b, gamma) = (w.mb.len, sac.settings.gamma as f32);
    // Each critic again on the same 2B rows with its statistics as they were: its second
    // half gives the targets, its first half the loss.
    let mut joint = Vec::new();
    concat_rows(&w.mb.obs, 3, &w.mb.act, 2, &mut joint);
    let mut next = Vec::new();
    concat_rows(&w.mb.next_obs, 3, &w.a_pi, 2, &mut next);
    joint.extend_from_slice(&next);
    let q: Vec<Vec<f32>> = (0..2)
        .map(|i| {
            let mut stats = before.theta_stats[i].clone();
            let bn = Some(Mode::training(&mut stats));
            let mut tape = Tape::default();
            let theta = &before.theta[i];
            let out = sac
                .critic
                .forward_with(theta, &joint, 2 * b, None, bn, &mut tape);
            assert_eq!(
                stats, sac.theta_stats[i],
                "the statistics moved once, by this pass"
            );
            out.to_vec()
        })
        .collect();
    let mut expect_loss = 0.0;
    for k in 0..b {
        let (r, d) = (w.mb.reward[k], w.mb.terminal[k]);
        let next_q = q[0][b + k].min(q[1][b + k]);
        let y = r + gamma * (1.0 - d) * (next_q - alpha * w.log_pi[k]);
        assert!(
            (w.y[k] - y).abs() <= 1e-5 * (1.0 + y.abs()),
            "{k}: {} vs {y}",
            w.y[k]
        );
        for qi in &q {
            expect_loss += 0.5 * ((qi[k] - y) as f64).powi(2) / b as f64;
        }
    }
    assert!((loss - expect_loss).abs() < 1e-5 * (1.0 + expect_loss));
    // The loss's gradient lies on the first half alone.
    assert!(w
        .dq
        .iter()
        .all(|dq| dq.len() == 2 * b && dq[b..].iter().all(|&g| g == 0.0)));
}

#[test]
fn crossq_critic_gradients_match_finite_differences_through_the_batch_statistics() {
    let mut sac = run(Sac::new(3, 2, crossq_tiny(), 4).unwrap(), 16, 2);
    let alpha = sac.crossq_targets();
    let stats = sac.theta_stats.clone();
    sac.joint_critic_forward(alpha);
    sac.critic_backward();
    let (y, sa, b) = (sac.work.y.clone(), sac.work.sa.clone(), sac.work.mb.len);
    // J_Q of critic 1 with the targets y held fixed, as a function of its parameters.
    let loss = |theta: &[f32]| -> f64 {
        let mut st = stats[0].clone();
        let bn = Some(Mode::training(&mut st));
        let mut tape = Tape::default();
        let q = sac
            .critic
            .forward_with(theta, &sa, 2 * b, None, bn, &mut tape);
        q[..b]
            .iter()
            .zip(&y)
            .map(|(q, y)| 0.5 * ((q - y) as f64).powi(2) / b as f64)
            .sum()
    };
    let theta = sac.theta[0].clone();
    let (analytic, h) = (&sac.work.q_grad[0], 1e-3f32);
    let mut err = (0.0f64, 0.0f64);
    for i in 0..theta.len() {
        let (mut plus, mut minus) = (theta.clone(), theta.clone());
        plus[i] += h;
        minus[i] -= h;
        let numeric = (loss(&plus) - loss(&minus)) / (2.0 * h as f64);
        err.0 += (analytic[i] as f64 - numeric).powi(2);
        err.1 += numeric.powi(2);
    }
    let rel = (err.0 / err.1).sqrt();
    assert!(rel < 2e-2, "relative error {rel}");
}

#[test]
fn decoded_learner_continues_bit_for_bit() {
    for settings in [
        tiny(),
        SacSettings {
            dropout: 0.1,
            layer_norm: true,
            actor_every: 3,
            ..tiny()
        },
        crossq_tiny(),
    ] {
        // Mid-run: the ring has wrapped (buffer 30 < 45 steps) and Adam has moments.
        let sac = run(Sac::new(3, 2, settings, 6).unwrap(), 45, 0);
        let saved = bytes(&sac);
        let mut r = Reader::open(&saved).unwrap();
        let loaded = Sac::decode(&mut r, sac.settings().clone()).unwrap();
        r.done().unwrap();
        assert_eq!(bytes(&loaded), saved);
        let (a, b) = (run(sac, 30, 7), run(loaded, 30, 7));
        assert_eq!(bytes(&a), bytes(&b));
    }
    let mut bad = bytes(&Sac::new(3, 2, tiny(), 0).unwrap());
    bad.truncate(bad.len() - 9);
    assert!(Reader::open(&bad).is_err());
}

#[test]
fn exploration_noise_does_not_depend_on_the_updates() {
    let mut with = Sac::new(3, 2, tiny(), 8).unwrap();
    let mut without = with.clone();
    let s = [0.1, -0.2, 0.3];
    for t in 0..30 {
        let a = with.act(&s, true).unwrap();
        without.act(&s, true).unwrap();
        with.observe(&s, &a, 1.0, &s, false, false).unwrap();
        without.observe(&s, &a, 1.0, &s, false, false).unwrap();
        if t >= 10 {
            with.update().unwrap();
        }
    }
    assert_eq!(with.explore_rng, without.explore_rng);
    // Before learning_starts: uniform actions within the bound; the mean action is tanh(mu).
    let mut sac = Sac::new(
        3,
        2,
        SacSettings {
            action_bound: 2.0,
            ..tiny()
        },
        0,
    )
    .unwrap();
    let acts: Vec<f64> = (0..50).flat_map(|_| sac.act(&s, true).unwrap()).collect();
    assert!(acts.iter().all(|a| a.abs() <= 2.0) && acts.iter().any(|a| a.abs() > 1.0));
    let mean = sac.act(&s, false).unwrap();
    assert_eq!(mean, sac.act(&s, false).unwrap());
    assert!(mean.iter().all(|a| a.abs() < 2.0));
}

#[test]
fn terminal_states_are_stored_and_truncations_bootstrap() {
    let mut sac = Sac::new(3, 2, tiny(), 0).unwrap();
    let s = [0.0; 3];
    sac.observe(&s, &[0.5, -0.5], 1.0, &s, true, false).unwrap();
    sac.observe(&s, &[0.5, -0.5], 1.0, &s, false, true).unwrap();
    let mut mb = Minibatch::default();
    let (mut terminals, mut rng) = ([0usize; 2], Rng::new(0, 0));
    for _ in 0..50 {
        sac.buffer.sample(&mut rng, 1, &mut mb);
        terminals[(mb.terminal[0] == 1.0) as usize] += 1;
    }
    assert!(terminals[0] > 0 && terminals[1] > 0, "{terminals:?}");
}

#[test]
fn bad_input_and_usage_are_errors() {
    assert!(matches!(Sac::new(0, 2, tiny(), 0), Err(Error::Setting(_))));
    assert!(matches!(
        Sac::new(
            3,
            2,
            SacSettings {
                gamma: 2.0,
                ..tiny()
            },
            0
        ),
        Err(Error::Setting(_))
    ));
    let mut sac = Sac::new(3, 2, tiny(), 0).unwrap();
    let s = [0.0; 3];
    let input = |r: Result<()>| matches!(r, Err(Error::Input(_)));
    assert!(matches!(sac.act(&[0.0; 2], true), Err(Error::Input(_))));
    assert!(matches!(
        sac.act(&[0.0, f64::NAN, 0.0], true),
        Err(Error::Input(_))
    ));
    assert!(input(sac.observe(&s, &[0.0], 0.0, &s, false, false)));
    assert!(input(sac.observe(
        &s,
        &[0.0, 0.0],
        f64::INFINITY,
        &s,
        false,
        false
    )));
    assert!(input(sac.observe(&s, &[0.0, 1.5], 0.0, &s, false, false)));
    assert!(input(sac.observe(
        &s,
        &[0.0, 0.0],
        0.0,
        &[0.0, 0.0, f64::NAN],
        false,
        false
    )));
    let huge = [0.0, 1e300, 0.0];
    assert!(input(sac.observe(
        &s,
        &[0.0, 0.0],
        0.0,
        &huge,
        false,
        false
    )));
    assert!(input(sac.observe(
        &s,
        &[0.0, 0.0],
        -1e300,
        &s,
        false,
        false
    )));
    assert!(matches!(sac.act(&huge, false), Err(Error::Input(_))));
    assert_eq!(sac.steps(), 0);
    assert!(matches!(sac.update(), Err(Error::Usage(_))));
}

#[test]
fn divergence_is_an_error() {
    let mut sac = run(Sac::new(3, 2, tiny(), 0).unwrap(), 12, 0);
    sac.theta[0][0] = f32::NAN;
    match sac.update() {
        Err(Error::Diverged(m)) => assert!(m.contains("not finite"), "{m}"),
        other => panic!("{other:?}"),
    }
    // An actor whose output is not finite says so rather than return NaN actions.
    let mu_bias = sac.phi.len() - 4; // the output layer's biases are [mu (2) | log std (2)]
    sac.phi[mu_bias] = f32::NAN;
    assert!(matches!(sac.act(&[1.0; 3], false), Err(Error::Diverged(_))));
}

#[test]
fn a_step_that_would_leave_the_parameters_non_finite_is_not_taken() {
    for settings in [tiny(), crossq_tiny()] {
        let mut sac = run(Sac::new(3, 2, settings, 0).unwrap(), 12, 0);
        // A finite critic weight so large that the critics' outputs overflow f32.
        sac.theta[0][0] = 3e38;
        let before = sac.clone();
        match sac.update() {
            Err(Error::Diverged(m)) => assert!(m.contains("not taken"), "{m}"),
            other => panic!("{other:?}"),
        }
        assert!(sac.is_finite());
        // Nothing learned moved (parameters, moments, statistics, counters): only the
        // generators, which drew the refused minibatch.
        let mut same = sac.clone();
        same.update_rng = before.update_rng.clone();
        same.dropout_rng = before.dropout_rng.clone();
        assert!(bytes(&same) == bytes(&before));
        assert_eq!(sac.updates(), before.updates());
        assert!(sac.act(&[0.5; 3], false).is_ok());
    }
}

/// The deterministic action of a [`MeanActor`] for `state`, in f64 from its documented formula.
fn mean_actor_f64(actor: &MeanActor, state: &[f64]) -> Vec<f64> {
    let mut h: Vec<f64> = state.iter().map(|&x| x as f32 as f64).collect();
    let last = actor.layers.len() - 1;
    for (l, layer) in actor.layers.iter().enumerate() {
        if let Some(bn) = &layer.input_norm {
            for (j, x) in h.iter_mut().enumerate() {
                let s = (bn.var[j] as f64 + actor.norm_eps as f64).sqrt();
                *x = bn.gain[j] as f64 * (*x - bn.mean[j] as f64) / s + bn.bias[j] as f64;
            }
        }
        let mut y: Vec<f64> = layer.bias.iter().map(|&b| b as f64).collect();
        for (i, x) in h.iter().enumerate() {
            for (j, yj) in y.iter_mut().enumerate() {
                *yj += x * layer.weight[i * layer.n_out + j] as f64;
            }
        }
        if l < last {
            y.iter_mut().for_each(|v| *v = v.max(0.0));
        }
        h = y;
    }
    h.iter().map(|u| u.tanh() * actor.action_bound).collect()
}

#[test]
fn the_mean_actor_reads_as_the_deterministic_action() {
    let bound = 2.5;
    for settings in [tiny(), crossq_tiny()] {
        let batch_norm = settings.batch_norm;
        let settings = SacSettings {
            action_bound: bound,
            actor_hidden: vec![8, 5],
            ..settings
        };
        let mut sac = run(Sac::new(3, 2, settings, 7).unwrap(), 40, 2);
        let actor = sac.mean_actor();
        let sizes: Vec<(usize, usize)> = actor.layers.iter().map(|l| (l.n_in, l.n_out)).collect();
        assert_eq!(
            sizes,
            [(3, 8), (8, 5), (5, 2)],
            "mu's columns only at the output"
        );
        for layer in &actor.layers {
            assert_eq!(layer.input_norm.is_some(), batch_norm);
            if let Some(bn) = &layer.input_norm {
                // Training passes moved the running statistics off their start (0 and 1).
                assert!(bn.mean.iter().any(|&m| m != 0.0) && bn.var.iter().any(|&v| v != 1.0));
            }
        }
        let mut rng = Rng::new(3, 1);
        for _ in 0..50 {
            let s: Vec<f64> = (0..3).map(|_| 3.0 * rng.normal()).collect();
            let want = mean_actor_f64(&actor, &s);
            let got = sac.act(&s, false).unwrap();
            for (g, w) in got.iter().zip(&want) {
                // f32 arithmetic against f64 of the same parameters: a few f32 roundings.
                assert!((g - w).abs() < 1e-5 * bound, "{got:?} vs {want:?}");
            }
        }
    }
}
