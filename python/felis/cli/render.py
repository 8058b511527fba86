"""``felis render``: writes :func:`felis.render_trial`'s clip and filmstrip."""

from __future__ import annotations

import argparse
from typing import Any

from felis.cli.arguments import SOURCE_HELP, run_folder_of, seed_number
from felis.pictures import render_trial


def add_parser(sub: Any) -> None:
    """The ``felis render`` command and its options, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "render",
        help="a clip and a filmstrip of one trial",
        description="Draw one trial of the mean action: a GIF or MP4 clip and "
        "a filmstrip PNG of poses along the track, in the style of the paper's "
        "Fig. 3. By default both go into the run folder (trial.gif, "
        "filmstrip.png).",
    )
    p.add_argument("source", metavar="RUN", help=SOURCE_HELP)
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
    p.set_defaults(command=run)


def run(args: argparse.Namespace) -> int:
    """``felis render``: writes the clip and filmstrip of :func:`felis.render_trial`; returns 0."""
    folder = run_folder_of(args.source)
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
