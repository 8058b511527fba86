"""``felis reproduce``: the command line of :func:`felis.experiments.reproduce.run`.

One command for every experiment, the experiment a positional choice: see
:mod:`felis.experiments.reproduce` for why ``baselines`` and ``stability`` are choices of it,
not commands of their own.
"""

from __future__ import annotations

import argparse
from typing import Any

from felis.experiments import baselines, paper, reproduce, stability


def add_parser(sub: Any) -> None:
    """The ``felis reproduce`` command and its options, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "reproduce",
        help="run the paper's experiments (a resumable sweep) and write figures and the table",
        description=(
            "Runs the paper's experiments with its settings on felis/HalfCheetah-v0 as one sweep "
            "over seeds and settings, resuming interrupted runs and skipping finished ones, then "
            "draws Fig. 2 and Fig. 3 and writes the results table. At full scale the sweep is "
            "20 to 30 core-hours: stop it any time and run the same command again. "
            "'baselines' runs Stable-Baselines3's SAC and TD3 (and SBX's SAC for speed) beside "
            "felis's Replaying BAC (needs the baselines and sbx extras; docs/baselines.md)."
        ),
    )
    p.add_argument(
        "experiment",
        choices=(*paper.EXPERIMENTS, "baselines", "stability", "suite", "robot"),
        help="fig2-bac (BAC, 10 runs), fig2-replay (Replaying BAC c0 = 30, 5 runs), "
        "fig2-intensity (c0 = 10, 30, 100, 300), fig3 (gaits), all (the paper's), baselines "
        "(SB3's SAC and TD3, SBX's SAC, beside Replaying BAC), or stability (the "
        f"{stability.PRESET} preset at c0 = 100 and 300, 10 runs, beside the paper's settings), "
        "or suite (felis's CrossQ on five MuJoCo bodies, 5 seeds x 300k steps each, beside "
        "the published figures), or robot (CrossQ and Replaying BAC on the Half-Cheetah served "
        "in a process of its own at 100 Hz, with and without 10 ms of latency, beside the "
        "simulated clock; a heavy learner inline against asynchronous)",
    )
    p.add_argument(
        "--sweep-dir",
        default=None,
        help="the sweep folder (default runs/paper; runs/baselines, runs/stability, "
        "runs/suite or runs/robot for those experiments)",
    )
    p.add_argument(
        "--results-dir",
        default=None,
        help="where figures, table and CSVs go (default docs/results/paper; "
        "docs/results/baselines, docs/results/stability, docs/results/suite or "
        "docs/results/robot for those experiments)",
    )
    p.add_argument(
        "--paper-sweep-dir",
        default=None,
        help="baselines, stability: the paper's sweep folder, whose Replaying BAC runs are "
        "shown beside "
        "(default: the committed CSVs in docs/results/paper/runs)",
    )
    p.add_argument(
        "--learners",
        choices=baselines.LEARNERS,
        default="all",
        help="baselines: run felis's runs, the baselines' (SB3's and SBX's), or all (default; "
        "the baselines need the baselines and sbx extras)",
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: a process pool on this machine (default); ray: a Ray cluster",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="parallel runs on the local pool (default: one per core)",
    )
    p.add_argument("--ray-address", default=None, help="the Ray cluster to join (default: local)")
    p.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="multiply every budget, e.g. 0.01 for a trial of the machinery",
    )
    p.add_argument("--seeds", type=int, default=None, help="at most this many seeds per setting")
    p.add_argument(
        "--runs",
        default=None,
        help="run only the runs whose names match one of these comma-separated shell patterns, "
        "e.g. 'sb3-td3-*,sbx-*' (a part of the sweep; the table still lists every run)",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="only draw and tabulate what the sweep folder holds",
    )
    p.set_defaults(command=run)


def run(args: argparse.Namespace) -> int:
    """``felis reproduce``: :func:`felis.experiments.reproduce.run` with the flags' values."""
    return reproduce.run(
        args.experiment,
        sweep_dir=args.sweep_dir,
        results_dir=args.results_dir,
        paper_sweep_dir=args.paper_sweep_dir,
        learners=args.learners,
        backend=args.backend,
        workers=args.workers,
        ray_address=args.ray_address,
        scale=args.scale,
        seeds=args.seeds,
        runs=args.runs,
        report_only=args.report_only,
    )
