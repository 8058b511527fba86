use super::*;
use crate::algorithms::Algorithm;

fn named(name: &str) -> Algorithm {
    Algorithm::parse(name).unwrap()
}

#[test]
fn paper_defaults_are_the_papers() {
    let r = Settings::paper(named("replaying-bac"));
    let v =
        |s: &Settings, names: &[&str]| -> Vec<f64> { names.iter().map(|n| s.value(n)).collect() };
    assert_eq!(
        v(
            &r,
            &[
                "actor_hidden",
                "critic_hidden",
                "sigma",
                "beta_theta",
                "beta_v"
            ]
        ),
        [80.0, 160.0, 5.0, 2.1e-5, 2.1e-5]
    );
    assert_eq!(
        v(
            &r,
            &["database_size", "gamma", "alpha", "rho", "c0", "c1", "b"]
        ),
        [30_000.0, 0.99, 0.99, 0.9, 30.0, 0.3, 3.0]
    );
    let b = Settings::paper(named("bac"));
    assert_eq!(
        v(&b, &["beta_theta", "beta_v", "gamma", "lambda"]),
        [5e-5, 5e-5, 0.99, 0.9]
    );
    for a in Algorithm::all() {
        Settings::paper(a).validate().unwrap();
    }
}

#[test]
fn nonsense_is_refused_with_a_reason() {
    let mut s = Settings::paper(named("replaying-bac"));
    for (key, bad) in [
        ("sigma", 0.0),
        ("sigma", f64::NAN),
        ("rho", 1.0),
        ("rho", -0.1),
        ("b", 1.0),
        ("database_size", 0.0),
        ("database_size", 2.5),
        ("database_size", 1e13),
        ("c0", -1.0),
        ("gamma", 1.0),
        ("beta_v", f64::INFINITY),
        ("step_halflife", -1.0),
        ("step_halflife", f64::INFINITY),
        ("step_decay_start", -1.0),
        ("target_tau", 0.0),
        ("target_tau", 1.5),
        ("actor_replay_share", 0.0),
        ("weight_decay", -1e-9),
        ("weight_decay", 1.0),
        ("weight_decay_start", -1.0),
    ] {
        let mut t = s.clone();
        let err = t.set(key, bad).unwrap_err().to_string();
        assert!(err.starts_with(key), "{key}={bad}: {err}");
        assert_eq!(t, s, "{key}={bad} left the settings as they were");
    }
    assert_eq!(
        s.set("c0", -1.0).unwrap_err().to_string(),
        "c0 must be a whole number from 0 to 100000 (got -1)"
    );
    // A value past any range is shown as typed, not as its hundreds of digits.
    let err = s.set("gamma", 1e300).unwrap_err().to_string();
    assert!(err.ends_with("(got 1e300)"), "{err}");
    assert!(s
        .set("lambda", 0.9)
        .unwrap_err()
        .to_string()
        .contains("rho"));
    let err = s.set("nonsense", 1.0).unwrap_err().to_string();
    assert!(err.contains("database_size"), "{err}");
    // Another learner's setting, with no reason of its own in the table: what this one has.
    let err = Settings::paper(named("sac"))
        .set("c0", 3.0)
        .unwrap_err()
        .to_string();
    assert!(
        err.starts_with("'c0' is not a setting of sac; its settings are: actor_hidden,"),
        "{err}"
    );
    s.set("c0", 0.0).unwrap();
    assert_eq!(s.get("c0"), Some(0.0));
}

#[test]
fn the_table_is_consistent() {
    let mut names: Vec<&str> = TABLE.iter().map(|s| s.name).collect();
    names.sort();
    names.dedup();
    assert_eq!(names.len(), TABLE.len(), "a setting is listed twice");
    for s in TABLE {
        for &(a, v) in s.defaults {
            let algorithm = Algorithm::parse(a).unwrap_or_else(|e| panic!("{}: {e}", s.name));
            s.check(v)
                .unwrap_or_else(|e| panic!("{a}'s default of {}: {e}", s.name));
            assert_eq!(Settings::paper(algorithm).get(s.name), Some(v));
        }
        assert!(!s.doc.is_empty() && !s.symbol.is_empty(), "{}", s.name);
    }
    for a in Algorithm::all() {
        assert!(a.settings().next().is_some(), "{a} has no settings");
    }
}
