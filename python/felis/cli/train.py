"""``felis train``: a run of :func:`felis.train`, or with ``--resume`` of :func:`felis.resume`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

import felis
from felis import presets
from felis.baselines import settings as baselines
from felis.cli.arguments import EXIT_SIGNAL, number_text, seed_number, whole_number
from felis.config import (
    CLOCKS,
    FIT_ASKED,
    FIT_MARGIN,
    LEARNING,
    SETTINGS,
    Config,
    ConfigError,
    all_algorithms,
    load_config,
    parse_toml,
)
from felis.runs import RunFolder, default_run_dir
from felis.training import check_run, make_env, resume, train

if TYPE_CHECKING:
    from felis._core import AlgorithmName

#: The SB3 baselines' settings that felis's own learners do not have (flags of their own).
_BASELINE_ONLY = [name for name in baselines.SETTINGS if name not in SETTINGS]
#: Those they share with felis's learners (the learners' flags).
_BASELINE_SHARED = [name for name in baselines.SETTINGS if name in SETTINGS]


def _defaults_text(name: str) -> str:
    parts = []
    for algorithm in felis.algorithms():
        settings = felis.default_settings(algorithm)
        if name in settings:
            parts.append(f"{algorithm} {number_text(settings[name])}")
    return "; ".join(parts)


def _env_option(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        parsed = parse_toml(f"v = {value}", source="--env-option")["v"]
    except ConfigError:
        parsed = value  # a bare word: a string
    return key, parsed


def add_parser(sub: Any) -> None:
    """The ``felis train`` command and its options, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "train",
        help="train an agent (Replaying BAC on felis/HalfCheetah-v0 by default)",
        description=(
            "Train an agent and save a run folder (config.toml, trials.csv, checkpoints/, "
            "tensorboard/). With no options: Replaying BAC on felis/HalfCheetah-v0 with the "
            "paper's settings for 7 robot hours in the simulated clock, seed 0, in "
            "runs/replaying-bac-HalfCheetah-v0-seed0. Options override --config, which "
            "overrides the defaults. Ctrl-C or SIGTERM finishes the step, writes a checkpoint "
            "and exits (130 or 143); continue with --resume."
        ),
    )
    run_group = p.add_argument_group("the run")
    run_group.add_argument(
        "--config",
        metavar="FILE",
        help="read the run from a TOML file (a run folder's config.toml works), or a preset: "
        + "; ".join(f"{name} ({presets.describe(name)})" for name in presets.names()),
    )
    run_group.add_argument(
        "--algorithm",
        metavar="NAME",
        help=f"one of {', '.join(all_algorithms())} (default replaying-bac; the sb3-* "
        "ones are Stable-Baselines3's, with the baselines extra; the sbx-* ones are SBX's, with "
        "the sbx extra)",
    )
    run_group.add_argument(
        "--env",
        metavar="ID",
        help="Gymnasium id: felis/HalfCheetah-v0 "
        "(default) or any task with Box observations and actions, e.g. "
        "Pendulum-v1, HalfCheetah-v5",
    )
    run_group.add_argument(
        "--env-option",
        metavar="KEY=VALUE",
        action="append",
        type=_env_option,
        help="a keyword argument of the environment, VALUE in TOML syntax "
        "(e.g. fall_penalty=300.0); repeat for more",
    )
    run_group.add_argument(
        "--seed",
        type=seed_number,
        metavar="N",
        help="seed of the agent and of the environment's first reset (default 0)",
    )
    budget = run_group.add_mutually_exclusive_group()
    budget.add_argument(
        "--robot-hours",
        type=float,
        metavar="H",
        help="budget in hours of robot time (default 7, the paper's Fig. 2)",
    )
    budget.add_argument("--steps", type=whole_number, metavar="N", help="budget in control steps")
    run_group.add_argument(
        "--clock",
        choices=CLOCKS,
        help="simulated: as fast as possible, nu(t) "
        "replays per step, reproducible (default); real-time: one step per "
        "control period of wall-clock time, replaying until each deadline",
    )
    run_group.add_argument(
        "--learning",
        choices=LEARNING,
        help="inline: learn between acting, until each deadline (default); async (real-time "
        "clock): a learner thread updates while the loop acts at once from the newest policy, "
        "for a learner whose update does not fit the period",
    )
    run_group.add_argument(
        "--fit-to-period",
        type=float,
        nargs="?",
        const=FIT_MARGIN,
        metavar="MARGIN",
        help="sac: before the first step, measure on this machine and keep the largest network "
        "(2 x 128 up to critics of 2 x 2048) whose step fits in (1 - MARGIN) of the task's "
        f"control period (default MARGIN {FIT_MARGIN}); the choice and its measurements go "
        "in config.toml",
    )
    run_group.add_argument(
        "--fit-ratios",
        type=lambda text: [whole_number(x) for x in text.split(",")],
        metavar="N,N",
        help="with --fit-to-period: the updates per step to try for each network, e.g. 1,2 "
        "(default: the run's updates_per_step)",
    )
    run_group.add_argument(
        "--kernels",
        choices=felis.kernel_names(),
        help="cap the Rust kernels (default auto: the fastest the CPU runs)",
    )
    files = p.add_argument_group("files")
    files.add_argument(
        "--run-dir",
        metavar="DIR",
        help="the run folder (default runs/<algorithm>-<env>-seed<seed>)",
    )
    files.add_argument("--force", action="store_true", help="replace the run folder if it exists")
    files.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue this run from its "
        "newest intact checkpoint (exactly, in the simulated clock), or start it over if it "
        "has neither a checkpoint nor a trial; only the budget, --progress and "
        "--no-tensorboard may be given with it",
    )
    files.add_argument(
        "--checkpoint-minutes",
        type=float,
        metavar="M",
        help="robot minutes between checkpoints (default 10)",
    )
    files.add_argument(
        "--keep-checkpoints",
        type=int,
        metavar="K",
        help="how many of the latest checkpoints to keep (default 3)",
    )
    files.add_argument(
        "--diagnose-every",
        type=int,
        metavar="N",
        help="trials between diagnoses of the networks in diagnostics.csv (default 10; 0: never)",
    )
    files.add_argument(
        "--no-tensorboard",
        action="store_true",
        help="write no TensorBoard scalars (written when tensorboard is installed)",
    )
    files.add_argument(
        "--progress",
        choices=("auto", "bar", "lines", "none"),
        default="auto",
        help="a progress bar, a line every 100 trials, or nothing (default: "
        "a bar on a terminal, lines otherwise)",
    )
    settings = p.add_argument_group(
        "learner settings",
        "the paper's values are the defaults; each applies to the "
        "algorithms whose defaults are listed",
    )
    for name, (meaning, whole) in SETTINGS.items():
        settings.add_argument(
            f"--{name.replace('_', '-')}",
            dest=f"setting_{name}",
            type=whole_number if whole else float,
            metavar="N" if whole else "X",
            help=f"{meaning} (default: {_defaults_text(name)})",
        )
    sb3 = p.add_argument_group(
        "SB3 and SBX baseline settings",
        f"of {', '.join(baselines.ALGORITHMS)} (rl-zoo3's HalfCheetah values are the defaults, "
        "SBX's own for sbx-crossq); "
        + ", ".join(f"--{name.replace('_', '-')}" for name in _BASELINE_SHARED)
        + " above apply to them too",
    )
    for name in _BASELINE_ONLY:
        meaning, whole = baselines.SETTINGS[name]
        sb3.add_argument(
            f"--{name.replace('_', '-')}",
            dest=f"setting_{name}",
            type=whole_number if whole else float,
            metavar="N" if whole else "X",
            help=meaning,
        )
    p.set_defaults(command=run)


def _config_from(args: argparse.Namespace) -> Config:
    config = load_config(args.config) if args.config else Config()
    changes: dict[str, Any] = {}
    for key in ("algorithm", "env", "seed", "clock", "learning", "kernels"):
        if getattr(args, key) is not None:
            changes[key] = getattr(args, key)
    if args.robot_hours is not None:
        changes.update(robot_hours=args.robot_hours, steps=None)
    if args.steps is not None:
        changes.update(steps=args.steps, robot_hours=None)
    if args.checkpoint_minutes is not None:
        changes["checkpoint_minutes"] = args.checkpoint_minutes
    if args.keep_checkpoints is not None:
        changes["keep_checkpoints"] = args.keep_checkpoints
    if args.diagnose_every is not None:
        changes["diagnose_every"] = args.diagnose_every
    settings = dict(config.settings)
    algorithm = changes.get("algorithm", config.algorithm)
    if algorithm != config.algorithm and settings:
        # Some of its settings would be dropped and others (sizes, steps) taken by a learner
        # they were not chosen for: say so rather than guess.
        shared = sorted(k for k in settings if k in _settings_of(algorithm))
        raise ConfigError(
            f"--config {args.config} sets the settings of {config.algorithm} "
            f"({', '.join(sorted(settings))}); --algorithm {algorithm} would drop "
            f"{len(settings) - len(shared)} of them and keep {', '.join(shared) or 'none'}: "
            f"use a config of {algorithm}, or leave --config out and give the settings as flags"
        )
    for name in [*SETTINGS, *_BASELINE_ONLY]:
        value = getattr(args, f"setting_{name}")
        if value is not None:
            settings[name] = value
    if args.fit_to_period is not None or args.fit_ratios is not None:
        # a fit asked for afresh: measured on this machine, whatever a file recorded
        fit = {k: v for k, v in config.fit.items() if k in FIT_ASKED}
        fit["margin"] = (
            args.fit_to_period if args.fit_to_period is not None else fit.get("margin", FIT_MARGIN)
        )
        if args.fit_ratios is not None:
            fit["ratios"] = args.fit_ratios
        changes["fit"] = fit
    options = dict(config.env_options)
    if "env" in changes and changes["env"] != config.env:
        options = {}
    options.update(dict(args.env_option or []))
    return config.replace(**changes, settings=settings, env_options=options).validate()


def _settings_of(algorithm: AlgorithmName) -> dict[str, float]:
    if baselines.is_baseline(algorithm):
        return baselines.defaults(algorithm)
    try:
        return felis.default_settings(algorithm)
    except ValueError:
        return {}


_RESUME_ALLOWED = {
    "robot_hours",
    "steps",
    "progress",
    "no_tensorboard",
    "resume",
    "command",
    "debug",
}


def run(args: argparse.Namespace) -> int:
    """Trains a new run, or with ``--resume`` continues one; returns the exit code."""
    tensorboard: bool | str = False if args.no_tensorboard else "auto"
    if args.resume:
        given = [
            k for k, v in vars(args).items() if k not in _RESUME_ALLOWED and v not in (None, False)
        ]
        if given:
            flag = "--" + given[0].removeprefix("setting_").replace("_", "-")
            raise ConfigError(
                f"--resume continues {args.resume} with its own configuration; {flag} cannot "
                "change it (start a new run instead)"
            )
        print(f"felis {felis.__version__}: resuming {args.resume}", flush=True)
        result = resume(
            args.resume,
            robot_hours=args.robot_hours,
            steps=args.steps,
            progress=args.progress,
            tensorboard=tensorboard,
        )
        return _report(result, args.resume)
    config = _config_from(args)
    run_dir = Path(args.run_dir) if args.run_dir else default_run_dir(config)
    # Every check before the first line of output: bad input prints its one line only.
    RunFolder.check_new(run_dir, force=args.force)
    check_run(config, make_env(config))
    hours = config.steps if config.steps is not None else (config.robot_hours or 7.0)
    unit = "steps" if config.steps is not None else "robot hours"
    print(
        f"felis {felis.__version__}: {config.algorithm} on {config.env}, seed {config.seed}, "
        f"{hours:g} {unit}, {config.clock} clock -> {run_dir}",
        flush=True,
    )
    result = train(
        config,
        run_dir=run_dir,
        force=args.force,
        progress=args.progress,
        tensorboard=tensorboard,
    )
    return _report(result, run_dir)


def _report(result: Any, run_dir: str | Path) -> int:
    if result.env is not None and hasattr(result.env, "close"):
        result.env.close()  # a served robot's link and process, a simulator's renderer
    wall = result.session_wall_time
    line = (
        f"{len(result.trials)} trials, robot time {result.robot_time / 3600:.3f} h in "
        f"{wall:.1f} s of wall time this session ({result.real_time_factor:.1f}x real time, "
        f"{1000 * result.wall_time_per_step:.2f} ms of wall time per step)"
    )
    if result.clock == "real-time" and result.session_steps:
        steps = result.session_steps
        line += (
            f"; missed {result.miss_share:.1%} of the deadlines ({result.deadline_misses} of "
            f"{steps}), {result.replays / steps:.0f} of nu(t) {result.replays_due / steps:.0f} "
            "replays per step"
        )
    if result.stopped in EXIT_SIGNAL:
        print(
            f"felis: stopped by {result.stopped} at step {result.steps}: {line}. Checkpoint "
            f"{result.checkpoint}; continue with: felis train --resume {run_dir}",
            flush=True,
        )
        return EXIT_SIGNAL[result.stopped]
    print(f"done: {line}. Run folder {run_dir}; next: felis evaluate {run_dir}", flush=True)
    return 0
