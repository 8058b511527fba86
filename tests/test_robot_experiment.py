"""``felis reproduce robot`` (felis.experiments.robot): the learners on the served Half-Cheetah
beside the simulated clock, and a report of how soon they learn and what the link did."""

from __future__ import annotations

from pathlib import Path

import pytest

from felis.cli import main
from felis.config import preset_config
from felis.experiments import robot

pytest.importorskip("zmq")


def test_the_sweep_is_each_learner_simulated_and_served_seed_by_seed() -> None:
    sweep = robot.robot_sweep()
    names = [s.name for s in sweep.runs]
    assert len(names) == 3 * 2 * 4 + 2
    assert names[:8] == [
        "crossq-small-simulated-seed0",
        "crossq-small-served-0ms-seed0",
        "crossq-small-served-10ms-seed0",
        "crossq-small-served-10ms-history2-seed0",
        "replaying-bac-stable-simulated-seed0",
        "replaying-bac-stable-served-0ms-seed0",
        "replaying-bac-stable-served-10ms-seed0",
        "replaying-bac-stable-served-10ms-history2-seed0",
    ]
    by_name = {s.name: s.config for s in sweep.runs}
    served = by_name["replaying-bac-stable-served-10ms-seed2"]
    assert served.env == "served:felis/HalfCheetah-v0" and served.clock == "real-time"
    assert served.env_options == {"seed": 2, "latency_ms": 10.0}
    assert served.settings == preset_config("replaying-bac-stable").settings
    assert served.robot_hours == 0.25 and served.learning == "inline"
    twin = by_name["replaying-bac-stable-served-10ms-history2-seed2"]
    assert twin.env_options == {**served.env_options, "command_history": 2}
    assert twin.replace(env_options=served.env_options) == served
    simulated = by_name["crossq-small-simulated-seed1"]
    assert (simulated.env, simulated.clock) == ("felis/HalfCheetah-v0", "simulated")
    inline, asynchronous = by_name["crossq-heavy-inline-seed0"], by_name["crossq-heavy-async-seed0"]
    assert inline.settings["critic_hidden"] == 512 == asynchronous.settings["critic_hidden"]
    assert (inline.learning, asynchronous.learning) == ("inline", "async")


def test_a_small_robot_sweep_runs_across_the_link_and_reports(tmp_path: Path) -> None:
    sweep_dir, results = tmp_path / "sweep", tmp_path / "results"
    argv = ["reproduce", "robot", "--sweep-dir", str(sweep_dir), "--results-dir", str(results)]
    argv += ["--scale", "0.006", "--seeds", "1", "--workers", "1", "--runs", "crossq-small-*"]
    assert main(argv) == 0
    text = (results / "results.md").read_text()
    for setting in ("simulated clock", "served, 0 ms added", "served, 10 ms added"):
        assert f"| CrossQ (crossq-small), {setting} | 1 |" in text
    # the served runs' accounts: the runner's response time was measured, nothing was lost
    served = [line for line in text.splitlines() if "served, 0 ms added | 1 |" in line]
    assert served and "0.00% |" in served[1]  # no message lost on loopback
    assert "Replaying BAC (replaying-bac-stable), served, 10 ms added | 0 |" in text
    assert (results / "runs" / "crossq-small-served-10ms-seed0.csv.gz").is_file()
