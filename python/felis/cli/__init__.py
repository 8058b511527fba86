"""The ``felis`` command: train, evaluate, render, plot, summary, export, bench, reproduce.

A thin layer over :func:`felis.train`, :func:`felis.resume`, :func:`felis.evaluate`,
:func:`felis.render_trial`, :func:`felis.learning_curves`, :func:`felis.summary.summary_table`,
:func:`felis.export_policy`,
:func:`felis.bench` and :mod:`felis.experiments.reproduce` (the paper's experiments). Bad input
(an unknown algorithm or environment, a setting out of range, an unreadable or mismatched
config or checkpoint, an existing run folder) is one line on standard error and exit code 2,
with nothing written. Anything else is a bug in felis: its traceback is shown, exit code 1.
``felis --debug`` (or ``FELIS_DEBUG=1``) shows the traceback of every error. Ctrl-C exits with
130: during a run after a checkpoint, before it without a word more.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import traceback
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from tqdm import tqdm

import felis
from felis import presets
from felis.atomic import atomic_file, write_text
from felis.baselines import settings as baselines
from felis.bench import bench
from felis.config import (
    CLOCKS,
    MAX_SEED,
    SETTINGS,
    Config,
    ConfigError,
    all_algorithms,
    load_config,
    parse_toml,
)
from felis.errors import USER_ERRORS, FelisError, FelisWarning
from felis.evaluation import evaluate
from felis.experiments import reproduce
from felis.export import export_policy
from felis.pictures import render_trial
from felis.plots import DIAGNOSTICS, learning_curves

if TYPE_CHECKING:
    from felis._core import AlgorithmName
from felis.runs import RunFolder, default_run_dir
from felis.summary import summary_table
from felis.training import check_run, make_env, resume, train

__all__ = ["main"]

EXIT_BAD_INPUT = 2
EXIT_SIGNAL = {"SIGINT": 130, "SIGTERM": 143}


#: A negative number in any notation; argparse before Python 3.13 takes ``-1e-3`` for an option.
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (no usage dump) with exit code 2, and which
    reads ``--actor-lr -1e-3`` as a value (to be refused by its range, not as an unknown flag)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def whole_number(text: str) -> int:
    """A whole number as the flags take it: ``1000000``, or as the help shows it, ``1e6``."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not value.is_integer():
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
    return int(value)


def seed_number(text: str) -> int:
    """A seed: a whole number that fits the 64 bits the learners' generators take."""
    seed = whole_number(text)
    if not 0 <= seed <= MAX_SEED:
        raise argparse.ArgumentTypeError(
            f"a seed is a whole number from 0 to {MAX_SEED}, got {text}"
        )
    return seed


def _number_text(value: float) -> str:
    """A default as the flags read it back: whole numbers without e-notation."""
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


def _defaults_text(name: str) -> str:
    parts = []
    for algorithm in felis.algorithms():
        settings = felis.default_settings(algorithm)
        if name in settings:
            parts.append(f"{algorithm} {_number_text(settings[name])}")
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


def _add_train(sub: Any) -> None:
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
    run = p.add_argument_group("the run")
    run.add_argument(
        "--config",
        metavar="FILE",
        help="read the run from a TOML file (a run folder's config.toml works), or a preset: "
        + "; ".join(f"{name} ({presets.describe(name)})" for name in presets.names()),
    )
    run.add_argument(
        "--algorithm",
        metavar="NAME",
        help=f"one of {', '.join(all_algorithms())} (default replaying-bac; the sb3-* "
        "ones are Stable-Baselines3's, with the baselines extra; the sbx-* ones are SBX's, with "
        "the sbx extra)",
    )
    run.add_argument(
        "--env",
        metavar="ID",
        help="Gymnasium id: felis/HalfCheetah-v0 "
        "(default) or any task with Box observations and actions, e.g. "
        "Pendulum-v1, HalfCheetah-v5",
    )
    run.add_argument(
        "--env-option",
        metavar="KEY=VALUE",
        action="append",
        type=_env_option,
        help="a keyword argument of the environment, VALUE in TOML syntax "
        "(e.g. fall_penalty=300.0); repeat for more",
    )
    run.add_argument(
        "--seed",
        type=seed_number,
        metavar="N",
        help="seed of the agent and of the environment's first reset (default 0)",
    )
    budget = run.add_mutually_exclusive_group()
    budget.add_argument(
        "--robot-hours",
        type=float,
        metavar="H",
        help="budget in hours of robot time (default 7, the paper's Fig. 2)",
    )
    budget.add_argument("--steps", type=whole_number, metavar="N", help="budget in control steps")
    run.add_argument(
        "--clock",
        choices=CLOCKS,
        help="simulated: as fast as possible, nu(t) "
        "replays per step, reproducible (default); real-time: one step per "
        "control period of wall-clock time, replaying until each deadline",
    )
    run.add_argument(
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
        "has none; only the budget, --progress and --no-tensorboard may be given with it",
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
    p.set_defaults(command=_train)


#: The SB3 baselines' settings that felis's own learners do not have (flags of their own).
_BASELINE_ONLY = [name for name in baselines.SETTINGS if name not in SETTINGS]
#: Those they share with felis's learners (the learners' flags).
_BASELINE_SHARED = [name for name in baselines.SETTINGS if name in SETTINGS]


def _add_others(sub: Any) -> None:
    source_help = "a run folder (its newest intact checkpoint) or a checkpoint file"
    p = sub.add_parser(
        "evaluate",
        help="average reward and speed of the mean action",
        description="Run the learned policy's mean action (no exploration, no "
        "learning) for N trials of a fresh environment and report the average "
        "reward per step and speed.",
    )
    p.add_argument("source", metavar="RUN", help=source_help)
    p.add_argument("--trials", type=int, default=10, metavar="N", help="trials to run (default 10)")
    p.add_argument(
        "--seed",
        type=seed_number,
        default=1_000_000,
        metavar="N",
        help="seed of the first trial (default 1000000, apart from training seeds)",
    )
    p.add_argument("--env", metavar="ID", help="environment id (default: the run's)")
    p.add_argument("--max-steps", type=int, metavar="N", help="cut each trial after N steps")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(command=_evaluate)

    p = sub.add_parser(
        "render",
        help="a clip and a filmstrip of one trial",
        description="Draw one trial of the mean action: a GIF or MP4 clip and "
        "a filmstrip PNG of poses along the track, in the style of the paper's "
        "Fig. 3. By default both go into the run folder (trial.gif, "
        "filmstrip.png).",
    )
    p.add_argument("source", metavar="RUN", help=source_help)
    p.add_argument(
        "--video",
        metavar="PATH",
        help="clip path, .gif or .mp4 (MP4 needs imageio-ffmpeg); default RUN/trial.gif",
    )
    p.add_argument(
        "--filmstrip", metavar="PATH", help="filmstrip path (.png); default RUN/filmstrip.png"
    )
    p.add_argument("--no-video", action="store_true", help="write no clip")
    p.add_argument("--no-filmstrip", action="store_true", help="write no filmstrip")
    p.add_argument(
        "--renderer",
        choices=("stick", "mujoco"),
        default="stick",
        help="stick figure (matplotlib, default) or MuJoCo's renderer (OpenGL, "
        "headless with MUJOCO_GL=egl)",
    )
    p.add_argument(
        "--seconds",
        type=float,
        metavar="S",
        help="robot seconds to draw at most (default: the whole trial)",
    )
    p.add_argument(
        "--start",
        type=float,
        default=0.0,
        metavar="S",
        help="robot seconds of the trial to run before drawing (default 0)",
    )
    p.add_argument(
        "--poses",
        type=int,
        default=None,
        metavar="N",
        help="poses in the filmstrip (default: about one per body length of track)",
    )
    p.add_argument(
        "--spread",
        type=float,
        default=None,
        metavar="M",
        help="extra metres between the filmstrip's poses, to separate them (default: what "
        "keeps them about a body length apart)",
    )
    p.add_argument("--fps", type=float, default=25.0, help="clip frame rate (default 25)")
    p.add_argument(
        "--seed",
        type=seed_number,
        default=1_000_000,
        metavar="N",
        help="seed of the trial (default 1000000)",
    )
    p.add_argument("--title", help="filmstrip title")
    p.set_defaults(command=_render)

    p = sub.add_parser(
        "plot",
        help="learning curves of one or more runs",
        description="Plot learning curves (as the paper's Fig. 2: the average "
        "reward per step of each trial, averaged over a window of trials) of "
        "run folders or per-trial CSV files.",
    )
    p.add_argument("sources", nargs="+", metavar="RUN", help="run folders or CSV files")
    p.add_argument(
        "-o",
        "--output",
        default="learning-curve.png",
        metavar="PNG",
        help="the picture to write (default learning-curve.png)",
    )
    p.add_argument(
        "--x",
        choices=("trial", "robot-hours"),
        help="x axis (default trial; robot-hours with --diagnostics)",
    )
    p.add_argument(
        "--y",
        nargs="+",
        metavar="COLUMN",
        help="CSV columns, one panel each (default mean_reward mean_speed; with --diagnostics "
        "every column of diagnostics.csv)",
    )
    p.add_argument(
        "--diagnostics",
        action="store_true",
        help="plot the runs' diagnostics.csv (replay statistics, weight norms, saturation, "
        "policy drift, the critic's error) instead of trials.csv; for a per-trial CSV "
        "NAME.csv or NAME-trials.csv, the NAME-diagnostics.csv[.gz] beside it",
    )
    p.add_argument(
        "--window",
        type=int,
        default=100,
        metavar="N",
        help="trials averaged per point (default 100)",
    )
    p.add_argument("--labels", nargs="+", metavar="LABEL", help="legend labels, one per run")
    p.add_argument("--title", help="figure title")
    p.set_defaults(command=_plot)

    p = sub.add_parser(
        "summary",
        help="a Markdown table: when runs reached levels, best and last, wall time",
        description="For each run: the robot hours until the mean reward per step over WINDOW "
        "consecutive trials first reached each LEVEL (a run that never did is marked, with its "
        "length), the best and the last such mean over the widest window, its wall time and "
        "real-time factor; with --at, where each run stood at those robot hours (and with "
        "--diagnostics, the medians of its diagnoses there). Prints Markdown.",
    )
    p.add_argument("sources", nargs="+", metavar="RUN", help="run folders or per-trial CSV files")
    p.add_argument(
        "--level",
        type=float,
        nargs="+",
        default=[1.0],
        metavar="X",
        help="levels of the mean reward per step (default 1.0, the paper table's)",
    )
    p.add_argument(
        "--window",
        type=int,
        nargs="+",
        default=[20, 100],
        metavar="N",
        help="trials averaged (default 20 and 100)",
    )
    p.add_argument(
        "--at",
        type=float,
        nargs="+",
        default=[],
        metavar="HOURS",
        help="also a table of where each run stood at these robot hours: the mean of each "
        "window's last trials by then",
    )
    p.add_argument(
        "--diagnostics",
        nargs="+",
        default=[],
        metavar="COLUMN",
        help="with --at: the median of these diagnostics.csv columns (e.g. critic_error "
        "mean_ln_product) over the --span robot hours before each mark",
    )
    p.add_argument(
        "--span",
        type=float,
        default=0.1,
        metavar="HOURS",
        help="with --diagnostics: the robot hours before each mark whose diagnoses are "
        "summarised (default 0.1)",
    )
    p.add_argument("-o", "--output", metavar="MD", help="also write the tables here (.md or .txt)")
    p.set_defaults(command=_summary)

    p = sub.add_parser(
        "export",
        help="the policy's weights as .npz (runs with NumPy alone)",
        description="Write the learned actor's weights as .npz. A NumPy-only "
        "snippet runs it: h = arctan([s, 1] @ hidden); mu = output @ [h, 1] "
        "(see docs/usage.md).",
    )
    p.add_argument("source", metavar="RUN", help=source_help)
    p.add_argument("-o", "--output", metavar="NPZ", help="default RUN/policy.npz")
    p.set_defaults(command=_export)

    p = sub.add_parser(
        "bench",
        help="real-time factor of the whole loop, as JSON",
        description="Measure robot seconds per wall second of the whole loop "
        "(felis/HalfCheetah-v0, agent, runner; paper's settings; one thread): "
        "BAC, Replaying BAC c0=30 and c0=100 in the simulated clock, then "
        "c0=100 in the real-time clock with its deadline misses. Prints JSON.",
    )
    p.add_argument(
        "--robot-minutes",
        type=float,
        default=5.0,
        metavar="M",
        help="robot minutes timed per simulated case (default 5)",
    )
    p.add_argument(
        "--real-time-seconds",
        type=float,
        default=60.0,
        metavar="S",
        help="wall seconds of the real-time case (default 60)",
    )
    p.add_argument("-o", "--output", metavar="JSON", help="also write the JSON here (.json)")
    p.set_defaults(command=_bench)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="felis",
        description=(
            "felis: real-time learning of continuous control with actor-critics and "
            "experience replay (Wawrzynski, 'A Cat-Like Robot Real-Time Learning to Run'). "
            "Run 'felis COMMAND --help' for a command's options."
        ),
    )
    parser.add_argument("--version", action="version", version=f"felis {felis.__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the traceback of every error, not only of bugs (or set FELIS_DEBUG=1)",
    )
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    _add_train(sub)
    _add_others(sub)
    reproduce.add_parser(sub)
    return parser


# -- commands ------------------------------------------------------------------------------
def _config_from(args: argparse.Namespace) -> Config:
    config = load_config(args.config) if args.config else Config()
    changes: dict[str, Any] = {}
    for key in ("algorithm", "env", "seed", "clock", "kernels"):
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


def _train(args: argparse.Namespace) -> int:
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


def _evaluate(args: argparse.Namespace) -> int:
    result = evaluate(
        args.source, trials=args.trials, seed=args.seed, env=args.env, max_steps=args.max_steps
    )
    if args.json:
        print(json.dumps(result.as_dict(), indent=2))
        return 0
    print(f"{'trial':>5} {'steps':>6} {'reward/step':>12} {'speed m/s':>10} {'distance m':>11}")
    for i, t in enumerate(result.trials, 1):
        end = "  fell" if t.fell else ""
        print(
            f"{i:5d} {t.steps:6d} {t.mean_reward:12.3f} {t.mean_speed:10.2f} "
            f"{t.distance:11.2f}{end}"
        )
    print(
        f"mean over {len(result.trials)} trials on {result.env}: reward/step "
        f"{result.mean_reward:.3f}, speed {result.mean_speed:.2f} m/s, falls {result.falls}"
    )
    return 0


def _run_folder_of(source: str) -> Path:
    path = Path(source)
    return path if path.is_dir() else path.parent.parent


def _render(args: argparse.Namespace) -> int:
    folder = _run_folder_of(args.source)
    video = None if args.no_video else (args.video or folder / "trial.gif")
    strip = None if args.no_filmstrip else (args.filmstrip or folder / "filmstrip.png")
    written = render_trial(
        args.source,
        video=video,
        filmstrip=strip,
        seed=args.seed,
        seconds=args.seconds,
        start=args.start,
        renderer=args.renderer,
        poses=args.poses,
        spread=args.spread,
        fps=args.fps,
        title=args.title,
    )
    for kind, path in written.items():
        print(f"{kind}: {path}")
    return 0


def _output_file(text: str, what: str, suffixes: tuple[str, ...]) -> Path:
    """``-o``'s file, refused unless it ends in one of ``suffixes``: a slip of the finger then
    never writes a table over a run's trials.csv or its checkpoint."""
    path = Path(text)
    if path.suffix.lower() not in suffixes:
        raise FelisError(f"{what} must be a {' or '.join(suffixes)} file, got {path.name!r}")
    return path


def _plot(args: argparse.Namespace) -> int:
    output = _output_file(args.output, "the plot", (".png", ".pdf", ".svg"))
    default_y = DIAGNOSTICS if args.diagnostics else ("mean_reward", "mean_speed")
    fig = learning_curves(
        args.sources,
        x=args.x or ("robot-hours" if args.diagnostics else "trial"),
        y=args.y or default_y,
        window=args.window,
        labels=args.labels,
        title=args.title,
        diagnostics=args.diagnostics,
    )
    with atomic_file(output) as f:
        fig.savefig(f, dpi=110, format=output.suffix.lower().lstrip("."))
    print(f"plot: {output}")
    return 0


def _summary(args: argparse.Namespace) -> int:
    output = args.output and _output_file(args.output, "the tables", (".md", ".txt"))
    text = summary_table(
        args.sources,
        levels=args.level,
        windows=args.window,
        marks=args.at,
        diagnostics=args.diagnostics,
        span=args.span,
    )
    print(text, end="")
    if output:
        write_text(output, text)
    return 0


def _export(args: argparse.Namespace) -> int:
    output = args.output or _run_folder_of(args.source) / "policy.npz"
    print(f"policy: {export_policy(args.source, output)}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    output = args.output and _output_file(args.output, "the benchmark's output", (".json",))
    result = bench(robot_minutes=args.robot_minutes, real_time_seconds=args.real_time_seconds)
    text = json.dumps(result, indent=2)
    print(text)
    if output:
        write_text(output, text + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Runs the ``felis`` command; returns its exit code. A bug's exception propagates (its
    traceback, exit code 1)."""
    debug = os.environ.get("FELIS_DEBUG", "").strip().lower() not in ("", "0", "false", "no", "off")
    with warnings.catch_warnings():
        warnings.simplefilter("always", FelisWarning)
        warnings.showwarning = _one_line_warnings(warnings.showwarning)
        return _main(argv, debug)


def _one_line_warnings(default: Any) -> Any:
    # felis' own warnings are one line, printed around a progress bar; others as Python does.
    def show(message: Any, category: type[Warning], *args: Any, **kwargs: Any) -> None:
        if issubclass(category, FelisWarning):
            tqdm.write(f"felis: warning: {message}", file=sys.stderr)
        else:
            default(message, category, *args, **kwargs)

    return show


def _main(argv: list[str] | None, debug: bool) -> int:
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as done:  # --help, --version, or a usage error (already printed)
            return int(done.code or 0) if not isinstance(done.code, str) else EXIT_BAD_INPUT
        debug = debug or args.debug
        return args.command(args)
    except KeyboardInterrupt:
        # Ctrl-C before a run's own handler is in place (which checkpoints and returns 130).
        _traceback_if(debug)
        return EXIT_SIGNAL["SIGINT"]
    except felis.DivergenceError as err:
        _traceback_if(debug)
        print(f"felis: learning diverged: {err}", file=sys.stderr)
        return 1
    except USER_ERRORS as err:
        _traceback_if(debug)
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"felis: error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as err:
        if err.filename is None:  # not a file the user named: a bug
            raise
        # A file or folder that cannot be read or written (missing, no permission, disk full).
        _traceback_if(debug)
        print(f"felis: error: {err.filename}: {err.strerror or err}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _traceback_if(debug: bool) -> None:
    if debug:
        traceback.print_exc(file=sys.stderr)

