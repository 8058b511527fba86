//! The rows of the settings table: each setting's kind, range and defaults.
use super::{Kind, Range, Setting};

/// The largest count a whole setting takes (sizes past it cannot be allocated anyway).
const MAX_WHOLE: f64 = 1e12;

const fn at_least(min: f64, rule: &'static str) -> Range {
    Range {
        min,
        min_open: false,
        max: f64::INFINITY,
        max_open: true,
        rule,
    }
}

const fn count(min: f64, rule: &'static str) -> Range {
    Range {
        max: MAX_WHOLE,
        max_open: false,
        ..at_least(min, rule)
    }
}

const fn above(min: f64, rule: &'static str) -> Range {
    Range {
        min_open: true,
        ..at_least(min, rule)
    }
}

/// A switch: a whole number, 0 (off) or 1 (on).
const SWITCH: Range = Range {
    max: 1.0,
    ..count(0.0, "0 or 1")
};

/// From `min` to `max`, both included.
const fn between(min: f64, max: f64, rule: &'static str) -> Range {
    Range {
        min,
        min_open: false,
        max,
        max_open: false,
        rule,
    }
}

const fn unit(max_open: bool, rule: &'static str) -> Range {
    Range {
        min: 0.0,
        min_open: false,
        max: 1.0,
        max_open,
        rule,
    }
}

// [ours] sac's networks, buffer and optimiser are f32: its real settings are bounded where they
// stay sensible and representable (a step, a rate or a factor that f32 rounds to 0 or 1 would
// silently stop learning; an alpha or action bound past f32's range overflows it).
/// Adam's learning rates of sac: below 1e-8 a step is lost in f32's rounding of the parameters.
const LEARNING_RATE: Range = between(1e-8, 1.0, "from 1e-8 to 1");

const BAC: &str = "bac";
const RBAC: &str = "replaying-bac";
const OLPOMDP: &str = "olpomdp";
const RQAC: &str = "replaying-qac";
const SAC: &str = "sac";

/// Every setting of every learner, with the paper's values as defaults (section 4; b and
/// OLPOMDP's step size are ours). The order is the one settings are listed in.
pub static TABLE: &[Setting] = &[
    Setting {
        name: "actor_hidden",
        symbol: "M^A",
        doc: "hidden units of the actor: arctan units of its one hidden layer (ReLU units of each in sac)",
        kind: Kind::Whole,
        range: count(1.0, "a whole number >= 1"),
        defaults: &[
            (BAC, 80.0),
            (RBAC, 80.0),
            (OLPOMDP, 80.0),
            (RQAC, 80.0),
            (SAC, 256.0),
        ],
        absent: "",
    },
    Setting {
        name: "critic_hidden",
        symbol: "M^C",
        doc: "hidden units of the critic V(s; v) (Q(s, a; v) in Replaying QAC; each twin Q and each hidden layer in sac)",
        kind: Kind::Whole,
        range: count(1.0, "a whole number >= 1"),
        defaults: &[(BAC, 160.0), (RBAC, 160.0), (RQAC, 160.0), (SAC, 256.0)],
        absent: " (it has no critic)",
    },
    Setting {
        name: "sigma",
        symbol: "sigma",
        doc: "the policy's standard deviation: C = sigma^2 I",
        kind: Kind::Real,
        range: above(0.0, "a finite number > 0"),
        defaults: &[(BAC, 5.0), (RBAC, 5.0), (OLPOMDP, 5.0), (RQAC, 5.0)],
        absent: "",
    },
    Setting {
        name: "beta_theta",
        symbol: "beta^theta",
        doc: "the actor's step size (a constant, as in the paper)",
        kind: Kind::Real,
        range: at_least(0.0, "a finite number >= 0"),
        defaults: &[
            (BAC, 5e-5),
            (RBAC, 2.1e-5),
            (OLPOMDP, 2.1e-5),
            (RQAC, 2.1e-5),
        ],
        absent: "",
    },
    Setting {
        name: "beta_v",
        symbol: "beta^v",
        doc: "the critic's step size",
        kind: Kind::Real,
        range: at_least(0.0, "a finite number >= 0"),
        defaults: &[(BAC, 5e-5), (RBAC, 2.1e-5), (RQAC, 2.1e-5)],
        absent: " (it has no critic)",
    },
    Setting {
        name: "gamma",
        symbol: "gamma",
        doc: "the discount factor",
        kind: Kind::Real,
        range: unit(true, "in [0, 1)"),
        defaults: &[(BAC, 0.99), (RBAC, 0.99), (RQAC, 0.99), (SAC, 0.99)],
        absent: " (alpha is its discount)",
    },
    Setting {
        name: "lambda",
        symbol: "lambda",
        doc: "the eligibility traces' decay (BAC only; in replay rho plays its role)",
        kind: Kind::Real,
        range: unit(false, "in [0, 1]"),
        defaults: &[(BAC, 0.9)],
        absent: " (replay has no lambda: rho plays its role, alpha rho matching gamma lambda)",
    },
    Setting {
        name: "alpha",
        symbol: "alpha",
        doc: "the discount of the replayed sum (equal to gamma in Replaying BAC)",
        kind: Kind::Real,
        range: unit(false, "in [0, 1]"),
        defaults: &[(RBAC, 0.99), (OLPOMDP, 0.99), (RQAC, 0.99)],
        absent: "",
    },
    Setting {
        name: "rho",
        symbol: "rho",
        doc: "K ~ Geom(rho), P(K = m) = (1 - rho) rho^m: the replayed sum's length",
        kind: Kind::Real,
        range: unit(true, "in [0, 1)"),
        defaults: &[(RBAC, 0.9), (OLPOMDP, 0.9), (RQAC, 0.9)],
        absent: "",
    },
    Setting {
        name: "database_size",
        symbol: "N",
        doc: "the database (sac: the replay buffer) keeps the N most recent transitions",
        kind: Kind::Whole,
        range: count(1.0, "a whole number >= 1"),
        defaults: &[
            (RBAC, 30_000.0),
            (OLPOMDP, 30_000.0),
            (RQAC, 30_000.0),
            (SAC, 1_000_000.0),
        ],
        absent: "",
    },
    Setting {
        name: "c0",
        symbol: "c0",
        doc: "nu(t) = min(c0, floor(c1 t)) replays per step: c0 at full intensity",
        kind: Kind::Whole,
        // [ours] 100,000 replays take about a second on one core: more is a slip, not a plan.
        range: between(0.0, 1e5, "a whole number from 0 to 100000"),
        defaults: &[(RBAC, 30.0), (OLPOMDP, 30.0), (RQAC, 30.0)],
        absent: "",
    },
    Setting {
        name: "c1",
        symbol: "c1",
        doc: "nu(t) = min(c0, floor(c1 t)) replays per step: c1 the ramp at the start",
        kind: Kind::Real,
        range: at_least(0.0, "a finite number >= 0"),
        defaults: &[(RBAC, 0.3), (OLPOMDP, 0.3), (RQAC, 0.3)],
        absent: "",
    },
    Setting {
        name: "b",
        symbol: "b",
        doc: "the cap of the cumulative density-ratio product",
        kind: Kind::Real,
        range: above(
            1.0,
            "a finite number > 1 (it caps the cumulative density ratio)",
        ),
        defaults: &[(RBAC, 3.0), (OLPOMDP, 3.0), (RQAC, 3.0)],
        absent: "",
    },
    // [ours] Options of the replay engine past the paper, each off at its default (the paper's
    // learner): more replays per step learn sooner but did not hold what they learned.
    Setting {
        name: "step_halflife",
        symbol: "H",
        doc: "after n replays both step sizes are beta H / (H + n), halved at n = H (0: constant, as in the paper)",
        kind: Kind::Real,
        range: at_least(0.0, "a finite number >= 0 (0: constant step sizes)"),
        defaults: &[(RBAC, 0.0), (OLPOMDP, 0.0), (RQAC, 0.0)],
        absent: " (a setting of the replay engine of replaying-bac, olpomdp and replaying-qac)",
    },
    Setting {
        name: "step_decay_start",
        symbol: "n0",
        doc: "replays at the constant step sizes before step_halflife's decrease begins: beta H / (H + max(0, n - n0)) (0: from the first replay)",
        kind: Kind::Real,
        range: at_least(0.0, "a finite number >= 0 (0: the decrease starts at once)"),
        defaults: &[(RBAC, 0.0), (OLPOMDP, 0.0), (RQAC, 0.0)],
        absent: " (a setting of the replay engine of replaying-bac, olpomdp and replaying-qac)",
    },
    Setting {
        name: "target_tau",
        symbol: "tau",
        doc: "the replayed sums bootstrap from a target critic, target <- (1 - tau) target + tau critic once per step (1: the critic itself, as in the paper)",
        kind: Kind::Real,
        range: Range {
            min_open: true,
            ..unit(false, "in (0, 1] (1: the critic itself)")
        },
        defaults: &[(RBAC, 1.0), (RQAC, 1.0)],
        absent: " (it has no critic)",
    },
    Setting {
        name: "actor_replay_share",
        symbol: "kappa",
        doc: "the share of replays that also step the actor, spread evenly; the critic steps on every replay (1: all, as in the paper)",
        kind: Kind::Real,
        range: Range {
            min_open: true,
            ..unit(false, "in (0, 1] (1: the actor steps on every replay)")
        },
        defaults: &[(RBAC, 1.0), (RQAC, 1.0)],
        absent: " (it has no critic: every replay steps the actor)",
    },
    Setting {
        name: "weight_decay",
        symbol: "lambda_w",
        doc: "each replay shrinks every parameter of the networks it stepped by the factor 1 - lambda_w f (f: the replay's step factor, 1 but with step_halflife), a step of the penalty lambda_w |w|^2 / 2 (0: none, as in the paper)",
        kind: Kind::Real,
        range: Range {
            max_open: true,
            ..unit(true, "in [0, 1) (0: no weight decay)")
        },
        defaults: &[(RBAC, 0.0), (OLPOMDP, 0.0), (RQAC, 0.0)],
        absent: " (a setting of the replay engine of replaying-bac, olpomdp and replaying-qac)",
    },
    Setting {
        name: "weight_decay_start",
        symbol: "n_w",
        doc: "replays without weight_decay before it begins: the take-off undecayed, then the decay (0: from the first replay)",
        kind: Kind::Real,
        range: at_least(0.0, "a finite number >= 0 (0: the decay starts at once)"),
        defaults: &[(RBAC, 0.0), (OLPOMDP, 0.0), (RQAC, 0.0)],
        absent: " (a setting of the replay engine of replaying-bac, olpomdp and replaying-qac)",
    },
    Setting {
        name: "mean_penalty",
        symbol: "kappa_mu",
        doc: "each replay that steps the actor also steps it down kappa_mu / 2 sum_d max(0, |mu_d(s_i)| - mean_bound)^2 at the replayed state, with the actor's step size: the policy's mean is pulled back where it leaves the actions the robot can take (0: none, as in the paper)",
        kind: Kind::Real,
        range: at_least(0.0, "a finite number >= 0 (0: no penalty)"),
        defaults: &[(RBAC, 0.0), (OLPOMDP, 0.0), (RQAC, 0.0)],
        absent: " (a setting of the replay engine of replaying-bac, olpomdp and replaying-qac)",
    },
    Setting {
        name: "mean_bound",
        symbol: "mu_max",
        doc: "the bound of the policy's mean that mean_penalty enforces: the agent's action that reaches the environment's limit (30, felis's action scale, which maps +-30 onto the environment's bounds)",
        kind: Kind::Real,
        range: Range {
            min_open: true,
            ..at_least(0.0, "a finite number > 0")
        },
        defaults: &[(RBAC, 30.0), (OLPOMDP, 30.0), (RQAC, 30.0)],
        absent: " (a setting of the replay engine of replaying-bac, olpomdp and replaying-qac)",
    },
    // Soft Actor-Critic (Haarnoja et al. 2018) with DroQ's options (Hiraoka et al. 2022); the
    // defaults are Stable-Baselines3's SAC with rl-zoo3's HalfCheetah hyperparameters.
    Setting {
        name: "hidden_layers",
        symbol: "L",
        doc: "hidden layers of the actor and of each critic (SB3: 2)",
        kind: Kind::Whole,
        range: Range {
            max: 16.0,
            ..count(1.0, "a whole number from 1 to 16")
        },
        defaults: &[(SAC, 2.0)],
        absent: " (its networks have one hidden layer)",
    },
    Setting {
        name: "batch_size",
        symbol: "B",
        doc: "transitions per minibatch (SB3: 256)",
        kind: Kind::Whole,
        range: count(1.0, "a whole number >= 1"),
        defaults: &[(SAC, 256.0)],
        absent: "",
    },
    Setting {
        name: "actor_lr",
        symbol: "lambda_pi",
        doc: "Adam's learning rate of the policy (SB3: 3e-4)",
        kind: Kind::Real,
        range: LEARNING_RATE,
        defaults: &[(SAC, 3e-4)],
        absent: " (its steps are beta_theta)",
    },
    Setting {
        name: "critic_lr",
        symbol: "lambda_Q",
        doc: "Adam's learning rate of the twin critics (SB3: 3e-4)",
        kind: Kind::Real,
        range: LEARNING_RATE,
        defaults: &[(SAC, 3e-4)],
        absent: " (its steps are beta_v)",
    },
    Setting {
        name: "alpha_lr",
        symbol: "lambda_alpha",
        doc: "Adam's learning rate of the temperature's logarithm (SB3: 3e-4)",
        kind: Kind::Real,
        range: LEARNING_RATE,
        defaults: &[(SAC, 3e-4)],
        absent: "",
    },
    Setting {
        name: "tau",
        symbol: "tau",
        doc: "the target critics' Polyak averaging rate (SB3: 0.005)",
        kind: Kind::Real,
        range: between(1e-6, 1.0, "from 1e-6 to 1 (1 copies the critics into the targets)"),
        defaults: &[(SAC, 0.005)],
        absent: "",
    },
    Setting {
        name: "updates_per_step",
        symbol: "G",
        doc: "critic updates per control step, the update-to-data ratio (SB3: 1; DroQ: 20)",
        kind: Kind::Whole,
        // [ours] The field's largest ratios are 20 (DroQ, REDQ); 10,000 updates of SB3's
        // networks take about a minute a step.
        range: between(1.0, 1e4, "a whole number from 1 to 10000"),
        defaults: &[(SAC, 1.0)],
        absent: " (its replays per step are c0 and c1)",
    },
    Setting {
        name: "actor_every",
        symbol: "d",
        doc: "the policy and temperature update once every d critic updates (SB3: 1; DroQ: G)",
        kind: Kind::Whole,
        range: count(1.0, "a whole number >= 1"),
        defaults: &[(SAC, 1.0)],
        absent: "",
    },
    Setting {
        name: "learning_starts",
        symbol: "T_0",
        doc: "steps of uniform random actions before updates start (rl-zoo3 HalfCheetah: 10000)",
        kind: Kind::Whole,
        range: count(0.0, "a whole number >= 0"),
        defaults: &[(SAC, 10_000.0)],
        absent: "",
    },
    Setting {
        name: "initial_alpha",
        symbol: "alpha_0",
        doc: "the entropy temperature at the start, tuned from there (SB3: 1)",
        kind: Kind::Real,
        range: between(1e-6, 1e6, "from 1e-6 to 1e6"),
        defaults: &[(SAC, 1.0)],
        absent: "",
    },
    Setting {
        name: "target_entropy",
        symbol: "H_bar / |A|",
        doc: "the entropy the temperature aims at, per action dimension (SB3: -1, i.e. -dim A)",
        kind: Kind::Real,
        range: between(-1e6, 1e6, "a number from -1e6 to 1e6"),
        defaults: &[(SAC, -1.0)],
        absent: "",
    },
    Setting {
        name: "dropout",
        symbol: "p",
        doc: "dropout probability in the critics' hidden layers (0: SAC; DroQ: 0.01)",
        kind: Kind::Real,
        range: between(0.0, 0.99, "from 0 to 0.99"),
        defaults: &[(SAC, 0.0)],
        absent: "",
    },
    Setting {
        name: "layer_norm",
        symbol: "LN",
        doc: "1: LayerNorm in the critics' hidden layers (0: SAC; DroQ: 1)",
        kind: Kind::Whole,
        range: SWITCH,
        defaults: &[(SAC, 0.0)],
        absent: "",
    },
    Setting {
        name: "batch_norm",
        symbol: "BN",
        doc: "1: CrossQ: batch renormalisation in the actor and the critics, which see (s, a) and (s', a') in one batch, and no target critics (0: SAC)",
        kind: Kind::Whole,
        range: SWITCH,
        defaults: &[(SAC, 0.0)],
        absent: "",
    },
    Setting {
        name: "adam_beta1",
        symbol: "beta_1",
        doc: "Adam's first-moment decay for every network and the temperature (SB3: 0.9; CrossQ: 0.5)",
        kind: Kind::Real,
        range: between(0.0, 0.999, "from 0 to 0.999"),
        defaults: &[(SAC, 0.9)],
        absent: "",
    },
    Setting {
        name: "action_bound",
        symbol: "a_max",
        doc: "actions are tanh(.) a_max (felis train: the environment's bound)",
        kind: Kind::Real,
        range: Range {
            min_open: true,
            ..between(0.0, 1e6, "a number > 0 and at most 1e6")
        },
        defaults: &[(SAC, 1.0)],
        absent: " (its Gaussian actions are not bounded)",
    },
];
