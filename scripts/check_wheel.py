"""Check an installed felis wheel: run by ``make check-wheel`` and the emulated checks beside it.

Run with an interpreter that has the wheel installed, from anywhere but ``python/`` (so that the
wheel's felis is imported, not the source tree's)::

    python scripts/check_wheel.py --machine aarch64 --kernels neon

It checks that felis imports from the installed wheel without loading MuJoCo or matplotlib (a
robot computer needs neither to act), that the presets were packaged, and that a Replaying BAC
and a SAC agent act, learn, and then act differently. Any failure exits non-zero with what was
wrong.
"""

from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path

import numpy as np

import felis
from felis import presets

SOURCE_TREE = Path(__file__).resolve().parents[1] / "python"
# What `import felis` must leave unloaded: the simulator and the plotting library.
HEAVY_MODULES = ("mujoco", "matplotlib")
OBS_DIM, ACT_DIM = 31, 6
STEPS = 20


def check(condition: bool, what: str) -> None:
    if not condition:
        sys.exit(f"check_wheel: {what}")


def new_agents() -> list[felis.Agent]:
    """A Replaying BAC and a SAC agent, small enough to learn in seconds under emulation."""
    return [
        felis.Agent("replaying-bac", OBS_DIM, ACT_DIM, seed=0),
        felis.Agent(
            "sac",
            OBS_DIM,
            ACT_DIM,
            seed=0,
            actor_hidden=64,
            critic_hidden=64,
            batch_size=8,
            learning_starts=8,
        ),
    ]


def check_agent(agent: felis.Agent, kernels: str | None) -> str:
    """Acts, observes and learns for a few steps; returns a line saying what it did."""
    algorithm = agent.algorithm
    if kernels is not None:
        check(agent.kernels == kernels, f"{algorithm} runs {agent.kernels} kernels, not {kernels}")
    rng = np.random.default_rng(0)
    probe = rng.standard_normal(OBS_DIM)
    before = agent.act(probe, explore=False)
    check(before.shape == (ACT_DIM,), f"{algorithm}: an action of shape {before.shape}")
    state = rng.standard_normal(OBS_DIM)
    replays = 0
    for _ in range(STEPS):
        action = agent.act(state)
        check(bool(np.all(np.isfinite(action))), f"{algorithm}: a non-finite action {action}")
        state = rng.standard_normal(OBS_DIM)
        agent.observe(float(-np.sum(action**2)), state, False, False)
        replays += agent.learn(max_replays=5)["replays"]
    after = agent.act(probe, explore=False)
    check(replays > 0, f"{algorithm} did not learn in {STEPS} steps")
    check(not np.array_equal(before, after), f"{algorithm}: learning left its policy unchanged")
    return f"{algorithm}: {replays} replays on {agent.kernels} kernels"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--machine", help="the platform.machine() expected, e.g. aarch64")
    parser.add_argument("--kernels", help="the kernels the agents must run, e.g. neon")
    args = parser.parse_args()

    check(
        not Path(felis.__file__).resolve().is_relative_to(SOURCE_TREE),
        f"felis was imported from the source tree ({felis.__file__}), not the wheel",
    )
    loaded = [name for name in HEAVY_MODULES if name in sys.modules]
    check(not loaded, f"import felis loaded {', '.join(loaded)}")
    if args.machine is not None:
        check(platform.machine() == args.machine, f"running on {platform.machine()}")
    check(bool(presets.names()), "no presets in the wheel")
    lines = [check_agent(agent, args.kernels) for agent in new_agents()]
    print(f"wheel ok: felis {felis.__version__} on {platform.machine()}, Python", end=" ")
    print(f"{platform.python_version()}; {'; '.join(lines)}; presets {presets.names()}")


if __name__ == "__main__":
    main()
