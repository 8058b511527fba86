use super::*;

fn agent(name: &str) -> Agent {
    let mut s = Settings::paper(Algorithm::parse(name).unwrap());
    s.set("actor_hidden", 4.0).unwrap();
    if s.get("database_size").is_some() {
        s.set("database_size", 50.0).unwrap();
    }
    Agent::new(s, 3, 2, 5, Simd::detect()).unwrap()
}

/// `n` transitions of a made-up task from `state`, ending as `end_at(t)` says.
fn run(a: &mut Agent, n: u64, end_at: impl Fn(u64) -> (bool, bool)) {
    let mut rng = Rng::new(9, 0);
    let mut state: Vec<f64> = (0..3).map(|_| rng.normal()).collect();
    for t in 0..n {
        a.act(&state, true).unwrap();
        let next: Vec<f64> = (0..3).map(|_| rng.normal()).collect();
        let (terminal, truncated) = end_at(t);
        a.observe(rng.normal(), &next, terminal, truncated).unwrap();
        a.learn(None, None).unwrap();
        state = next;
    }
}

#[test]
fn calls_out_of_order_and_bad_input_are_refused() {
    let mut a = agent("bac");
    let before = a.to_bytes().unwrap();
    assert!(matches!(
        a.observe(0.0, &[0.0; 3], false, false),
        Err(Error::Usage(_))
    ));
    a.act(&[0.0; 3], true).unwrap();
    assert!(matches!(a.act(&[0.0; 3], true), Err(Error::Usage(_))));
    assert!(matches!(a.act(&[0.0; 2], false), Err(Error::Input(_))));
    assert!(matches!(
        a.observe(f64::NAN, &[0.0; 3], false, false),
        Err(Error::Input(_))
    ));
    a.observe(0.0, &[0.0; 3], false, false).unwrap();
    assert_eq!(a.steps(), 1);
    assert_ne!(a.to_bytes().unwrap(), before);
}

#[test]
fn terminal_and_truncated_transitions_end_a_trial_and_a_jump_ends_one_too() {
    for name in ["bac", "replaying-bac"] {
        let mut a = agent(name);
        run(&mut a, 30, |t| (t % 10 == 9, t % 10 == 4));
        assert_eq!((a.steps(), a.trials()), (30, 6), "{name}");
        assert!(
            a.expected_state.is_none(),
            "a terminal transition expects no state"
        );
        // A continuing transition, then a state elsewhere: the trial ended there.
        run(&mut a, 1, |_| (false, false));
        assert!(a.expected_state.is_some());
        run(&mut a, 1, |_| (false, false));
        assert_eq!(a.trials(), 7, "{name}");
    }
}

#[test]
fn bac_takes_v_terminal_0_and_bootstraps_a_truncated_trial() {
    // Past the first steps the critic's output layer (0 at the start) gives V(s) != 0.
    let mut a = agent("bac");
    run(&mut a, 20, |_| (false, false));
    let (s, next, elsewhere) = ([0.2, 0.4, -0.1], [0.5, -0.3, 0.9], [-1.0, 0.0, 1.0]);
    let after = |terminal: bool, truncated: bool| {
        let mut b = a.clone();
        b.act(&s, true).unwrap();
        b.observe(0.3, &next, terminal, truncated).unwrap();
        b.act(&elsewhere, true).unwrap();
        b.to_bytes().unwrap()
    };
    // Truncated: d_t bootstraps from V(s_{t+1}) and the traces restart, as when the trial
    // goes on but the next state is elsewhere. Terminal: d_t takes V(s_{t+1}) = 0.
    let (terminal, truncated, continued) =
        (after(true, false), after(false, true), after(false, false));
    assert_eq!(truncated, continued);
    assert_ne!(terminal, truncated);
}

#[test]
fn a_restored_agent_continues_bit_for_bit() {
    for algorithm in Algorithm::all() {
        let mut a = agent(algorithm.name());
        run(&mut a, 40, |t| (t == 17, t == 31));
        let mut b = Agent::from_bytes(&a.to_bytes().unwrap(), a.simd()).unwrap();
        run(&mut a, 25, |t| (false, t == 12));
        run(&mut b, 25, |t| (false, t == 12));
        assert_eq!(a.to_bytes().unwrap(), b.to_bytes().unwrap(), "{algorithm}");
    }
}

#[test]
fn batched_reads_match_one_state_at_a_time_and_change_nothing() {
    let mut a = agent("replaying-bac");
    run(&mut a, 60, |t| (t % 20 == 19, false)); // an output layer that is no longer 0
    let before = a.to_bytes();
    let states = [0.1, -0.4, 0.9, 1.5, 0.0, -2.0];
    let (mu, v) = (a.mean_actions(&states).unwrap(), a.values(&states).unwrap());
    for (row, s) in states.chunks(3).enumerate() {
        assert_eq!(
            &mu[row * 2..row * 2 + 2],
            a.act(s, false).unwrap().as_slice()
        );
        assert_eq!(v[row], a.value(s).unwrap());
    }
    assert!(mu.iter().any(|&m| m != 0.0));
    assert_eq!(a.to_bytes(), before);
    assert!(matches!(a.values(&states[..4]), Err(Error::Input(_))));
    assert!(matches!(
        agent("sac").mean_actions(&states),
        Err(Error::Usage(_))
    ));
    // Layer norms: the hidden layer's (obs_dim + 1) x hidden weights, then the rest.
    let critic = a.critic().unwrap();
    let split = 4 * critic.n_hidden;
    let by_hand = |w: &[f64]| w.iter().map(|x| x * x).sum::<f64>().sqrt();
    let (hidden, output) = critic.layer_norms();
    assert_eq!(hidden, by_hand(&critic.params[..split]));
    assert_eq!(output, by_hand(&critic.params[split..]));
    assert!(output > 0.0 && hidden > 0.0);
}

#[test]
fn a_critic_of_state_and_action_has_no_value_of_a_state() {
    assert!(agent("bac").value(&[0.0; 3]).is_ok());
    assert!(agent("replaying-bac").value(&[0.0; 3]).is_ok());
    assert!(matches!(
        agent("replaying-qac").value(&[0.0; 3]),
        Err(Error::Usage(_))
    ));
    assert!(matches!(
        agent("olpomdp").value(&[0.0; 3]),
        Err(Error::Usage(_))
    ));
}

#[test]
fn a_transition_ends_its_trial_one_way() {
    let mut a = agent("replaying-bac");
    a.act(&[0.0; 3], true).unwrap();
    let err = a.observe(0.0, &[0.0; 3], true, true).unwrap_err();
    assert!(
        matches!(&err, Error::Input(m) if m.contains("one way")),
        "{err}"
    );
    a.observe(0.0, &[0.0; 3], true, false).unwrap();
    assert_eq!((a.steps(), a.trials()), (1, 1));
}

#[test]
fn time_budgets_past_the_clock_are_refused_not_a_panic() {
    let now = Instant::now();
    assert_eq!(deadline_after(now, 0.0).unwrap(), now);
    assert!(deadline_after(now, MAX_TIME_BUDGET).is_ok());
    for t in [
        9.2e18,
        1e300,
        f64::INFINITY,
        -1.0,
        f64::NAN,
        MAX_TIME_BUDGET * 1.01,
    ] {
        let err = deadline_after(now, t).unwrap_err();
        assert!(
            matches!(&err, Error::Input(m) if m.contains("None")),
            "{t}: {err}"
        );
    }
}

/// Exploring steps from one state with `reward`, until the first error.
fn rewarded(a: &mut Agent, reward: f64, steps: usize) -> Result<()> {
    for _ in 0..steps {
        a.act(&[0.0; 3], true)?;
        a.observe(reward, &[0.0; 3], false, false)?;
        a.learn(None, None)?;
    }
    Ok(())
}

#[test]
fn every_learner_diverges_on_huge_rewards_and_a_diverged_agent_is_not_saved() {
    for name in ["bac", "replaying-bac"] {
        let mut a = agent(name);
        rewarded(&mut a, 1.0, 5).unwrap();
        assert!(!a.diverged());
        // 1e308 is finite, but the values it asks the critic for are not.
        let err = rewarded(&mut a, 1e308, 20).unwrap_err();
        assert!(matches!(err, Error::Diverged(_)), "{name}: {err}");
        assert!(a.diverged());
        for err in [
            a.to_bytes().unwrap_err(),
            a.act(&[0.0; 3], false).unwrap_err(),
            a.learn(Some(1), None).unwrap_err(),
        ] {
            assert!(matches!(err, Error::Diverged(_)), "{name}: {err}");
        }
        // What an earlier felis would have saved is refused on load.
        let bytes = checkpoint::encode(&a, &*a.learner, &a.replay_rng).unwrap();
        // (BAC's diverged TD error is not in its checkpoint: its parameters may be finite.)
        match Agent::from_bytes(&bytes, a.simd()) {
            Err(Error::Checkpoint(m)) => assert!(m.contains("diverged"), "{m}"),
            other => assert!(name == "bac" && other.is_ok(), "{name}: {other:?}"),
        }
    }
}

#[test]
fn learning_in_slices_is_bit_for_bit_learning_at_once_and_a_poll_can_end_it() {
    for algorithm in Algorithm::all() {
        let mut a = agent(algorithm.name());
        if algorithm.name() == "sac" {
            let mut s = a.settings().clone();
            s.set("learning_starts", 10.0).unwrap();
            s.set("batch_size", 8.0).unwrap();
            a = Agent::new(s, 3, 2, 5, Simd::detect()).unwrap();
        }
        run(&mut a, 30, |t| (t == 17, false));
        let mut b = a.clone();
        let whole = a.learn(Some(400), None).unwrap();
        let mut polls = 0;
        let sliced = b
            .learn_in_slices(Some(400), None, Some(Duration::from_micros(30)), || {
                polls += 1;
                Ok(())
            })
            .unwrap();
        assert_eq!(whole, sliced, "{algorithm}");
        assert_eq!(a.to_bytes().unwrap(), b.to_bytes().unwrap(), "{algorithm}");
        if whole.replays > 0 {
            assert!(polls > 1, "{algorithm}: {polls} polls");
            // A poll's error (a Ctrl-C) ends learning there; what was learned stays learned.
            let stop = Error::Usage("interrupted".into());
            let r = b.learn_in_slices(
                Some(1_000_000_000),
                None,
                Some(Duration::from_micros(30)),
                || Err(stop.clone()),
            );
            assert_eq!(r.unwrap_err(), stop);
            assert!(!b.diverged() && b.to_bytes().is_ok(), "{algorithm}");
        }
    }
}

#[test]
fn values_past_the_learners_precision_are_refused_and_change_nothing() {
    let mut a = agent("sac");
    run(&mut a, 5, |_| (false, false));
    let before = a.to_bytes().unwrap();
    let huge = [0.0, 1e39, 0.0];
    for err in [
        a.act(&huge, false).unwrap_err(),
        a.act(&[3.4e38, 0.0, 0.0], true).unwrap_err(),
    ] {
        assert!(
            matches!(&err, Error::Input(m) if m.contains("f32")),
            "{err}"
        );
    }
    a.act(&[0.0; 3], true).unwrap();
    let err = a.observe(1e39, &[0.0; 3], false, false).unwrap_err();
    assert!(
        matches!(&err, Error::Input(m) if m.contains("reward")),
        "{err}"
    );
    let err = a.observe(0.0, &huge, false, false).unwrap_err();
    assert!(
        matches!(&err, Error::Input(m) if m.contains("next_state")),
        "{err}"
    );
    a.observe(0.0, &[0.0; 3], false, false).unwrap();
    assert!(!a.diverged());
    // The paper's learners compute in f64: the same state gives a finite action.
    let mut b = agent("replaying-bac");
    assert!(b.act(&huge, false).unwrap().iter().all(|x| x.is_finite()));
    let mut c = Agent::from_bytes(&before, a.simd()).unwrap();
    c.act(&[0.0; 3], true).unwrap();
    c.observe(0.0, &[0.0; 3], false, false).unwrap();
    assert_eq!(c.to_bytes().unwrap(), a.to_bytes().unwrap());
}
