"""``felis train``: a run of :func:`felis.train`, or with ``--resume`` of :func:`felis.resume`."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import felis
from felis import presets
from felis.baselines import settings as baselines
from felis.cli.arguments import (
    EXIT_SIGNAL,
    HelpSection,
    number_text,
    seed_number,
    whole_number,
)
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
    settings_of,
)
from felis.errors import FelisError
from felis.runs import RunFolder, default_run_dir
from felis.training import check_run, make_env, resume, train

#: Every learner's setting, felis's then the baselines' own: whether it is a whole number. A
#: name that several learners share is one flag, whichever learner the run has.
SETTING_FLAGS: dict[str, bool] = {name: whole for name, (_, whole) in SETTINGS.items()} | {
    name: whole for name, (_, whole) in baselines.SETTINGS.items() if name not in SETTINGS
}

#: The libraries of the baselines and the extras that install them.
_LIBRARIES = {"sb3": ("Stable-Baselines3", "baselines"), "sbx": ("SBX", "sbx")}


def _flag(name: str) -> str:
    return f"--{name.replace('_', '-')}"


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
            "and exits (130 or 143); continue with --resume. The learners' settings follow the "
            "run's options, under a heading for each learner; with --algorithm NAME or --config "
            "FILE, --help shows that learner's alone."
        ),
        more_help=_learner_sections,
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
    env_group = p.add_argument_group("the environment")
    env_group.add_argument(
        "--env",
        metavar="ID",
        help="Gymnasium id: felis/HalfCheetah-v0 "
        "(default) or any task with Box observations and actions, e.g. "
        "Pendulum-v1, HalfCheetah-v5; served:ID for that task served in a process of its own, "
        "robot:ADDRESS for a robot served there",
    )
    env_group.add_argument(
        "--env-option",
        metavar="KEY=VALUE",
        action="append",
        type=_env_option,
        help="a keyword argument of the environment, VALUE in TOML syntax "
        "(e.g. fall_penalty=300.0); repeat for more",
    )
    pace = p.add_argument_group("the clock and the pace of learning")
    pace.add_argument(
        "--clock",
        choices=CLOCKS,
        help="simulated: as fast as possible, nu(t) "
        "replays per step, reproducible (default); real-time: one step per "
        "control period of wall-clock time, replaying until each deadline",
    )
    pace.add_argument(
        "--learning",
        choices=LEARNING,
        help="inline: learn between acting, until each deadline (default); async (real-time "
        "clock): a learner thread updates while the loop acts at once from the newest policy, "
        "for a learner whose update does not fit the period",
    )
    pace.add_argument(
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
    pace.add_argument(
        "--fit-ratios",
        type=lambda text: [whole_number(x) for x in text.split(",")],
        metavar="N,N",
        help="with --fit-to-period: the updates per step to try for each network, e.g. 1,2 "
        "(default: the run's updates_per_step)",
    )
    pace.add_argument(
        "--kernels",
        choices=felis.kernel_names(),
        help="cap the Rust kernels (default auto: the fastest the CPU runs)",
    )
    files = p.add_argument_group("the run folder, checkpoints and logs")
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
    # The settings are parsed here, one flag each; the help shows them by learner
    # (_learner_sections), and the learner refuses one it does not have.
    for name, whole in SETTING_FLAGS.items():
        p.add_argument(
            _flag(name),
            dest=f"setting_{name}",
            type=whole_number if whole else float,
            metavar="N" if whole else "X",
            help=argparse.SUPPRESS,
        )
    p.set_defaults(command=run)


def _learner_sections(arguments: Sequence[str]) -> list[HelpSection]:
    """The help's settings: a section for each learner, or for the one that ``--algorithm``
    names, else ``--config`` (with the values that --config gives)."""
    config = _help_config(_last_value(arguments, "--config"))
    algorithm = _last_value(arguments, "--algorithm") or (config.algorithm if config else None)
    if algorithm not in all_algorithms():  # none named (or a slip, which the run reports)
        return [_learner_section(name, {}) for name in all_algorithms()]
    given = config.settings if config is not None and config.algorithm == algorithm else {}
    return [_learner_section(algorithm, given)]


def _last_value(arguments: Sequence[str], flag: str) -> str | None:
    # As argparse reads them: "--flag VALUE" or "--flag=VALUE", the last one counting.
    value = None
    for i, argument in enumerate(arguments):
        if argument == flag and i + 1 < len(arguments):
            value = arguments[i + 1]
        elif argument.startswith(flag + "="):
            value = argument.removeprefix(flag + "=")
    return value


def _help_config(source: str | None) -> Config | None:
    if source is None:
        return None
    try:
        return load_config(source)
    except (FelisError, OSError):  # the help is shown without it; the run says what is wrong
        return None


def _learner_section(algorithm: str, given: dict[str, float]) -> HelpSection:
    meanings = baselines.SETTINGS if baselines.is_baseline(algorithm) else SETTINGS
    entries = []
    for name, default in settings_of(algorithm).items():
        meaning, whole = meanings[name]
        values = f"default {number_text(default)}"
        if name in given:
            values += f"; --config: {number_text(given[name])}"
        entries.append(
            argparse.Action(
                [_flag(name)],
                dest=f"setting_{name}",
                metavar="N" if whole else "X",
                help=f"{meaning} ({values})".replace("%", "%%"),
            )
        )
    return f"{algorithm} settings", _about(algorithm), entries


#: Where each learner's defaults come from.
_ORIGINS = {
    "bac": "the paper's",
    "replaying-bac": "the paper's (b = 3 is felis's)",
    "olpomdp": "the paper's (b = 3 and the step sizes are felis's)",
    "replaying-qac": "the paper's (b = 3 is felis's)",
    "sac": "SB3's, rl-zoo3's for HalfCheetah",
    "sbx-crossq": "SBX's own, with the replay buffer of the other baselines",
}


def _about(algorithm: str) -> str:
    origin = _ORIGINS.get(algorithm, "rl-zoo3's for HalfCheetah")
    if not baselines.is_baseline(algorithm):
        doc = next(a["doc"] for a in felis.algorithm_schema() if a["name"] == algorithm)
        return f"{doc}; the defaults are {origin}"
    library, extra = _LIBRARIES[baselines.library(algorithm)]
    name = baselines.ALGORITHMS[algorithm]
    return f"{library}'s {name} (the {extra} extra); the defaults are {origin}"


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
        shared = sorted(k for k in settings if k in settings_of(algorithm))
        raise ConfigError(
            f"--config {args.config} sets the settings of {config.algorithm} "
            f"({', '.join(sorted(settings))}); --algorithm {algorithm} would drop "
            f"{len(settings) - len(shared)} of them and keep {', '.join(shared) or 'none'}: "
            f"use a config of {algorithm}, or leave --config out and give the settings as flags"
        )
    for name in SETTING_FLAGS:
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
