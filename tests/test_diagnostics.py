"""Diagnostics: the networks' probe, the per-trial rows, diagnostics.csv through resumes."""

from __future__ import annotations

import csv
import gzip
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import felis
from felis.diagnostics import (
    DIAGNOSTIC_COLUMNS,
    NETWORK_COLUMNS,
    NetworkProbe,
    ReplaySums,
    discounted_returns,
)
from felis.envs import FunctionEnv
from felis.runner import Runner

FAST: dict[str, Any] = {"c0": 3, "database_size": 2000}


def test_discounted_returns_by_hand() -> None:
    g = discounted_returns([1.0, 2.0, 3.0], 0.5, tail=8.0)
    np.testing.assert_allclose(g, [1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 8, 2 + 1.5 + 2, 3 + 4])


def test_the_probe_measures_saturation_drift_and_the_critics_error() -> None:
    agent = felis.Agent("replaying-bac", 2, 1, seed=1, sigma=1.0, beta_theta=1e-2)
    rng = np.random.default_rng(0)
    states = rng.normal(size=(40, 2))
    rewards = list(rng.normal(size=40))
    probe = NetworkProbe(2, action_scale=0.05)
    assert probe.records(1), "the first trial's states make the probe set"
    assert probe.diagnose(agent, 1, states, rewards, states[0], True) == {}
    assert probe.probe is not None and len(probe.probe) == 40
    first = probe.diagnose(agent, 2, states, rewards, states[0], True)
    # A fresh actor's output layer is 0: mu = 0, nothing saturated, and no drift measured yet.
    assert first["saturation"] == 0.0 and first["actor_output_norm"] == 0.0
    assert "policy_drift" not in first
    again = probe.diagnose(agent, 4, states, rewards, states[0], True)
    assert again["policy_drift"] == 0.0, "the agent did not change"
    for t in range(300):  # learn: mu moves
        agent.act(states[t % 40])
        agent.observe(float(rewards[t % 40]), states[(t + 1) % 40], t % 40 == 39, False)
        agent.learn(max_replays=20)
    mu = agent.mean_actions(probe.probe)
    probe.action_scale = float(np.median(np.abs(mu)))  # half the outputs above it
    moved = probe.diagnose(agent, 6, states, rewards, states[5], False)
    assert moved["policy_drift"] == pytest.approx(np.mean(np.abs(mu)), rel=1e-12)
    assert moved["saturation"] == 0.5
    # The critic against the discounted return, the cut trial bootstrapped from V(s_T).
    values = np.array([agent.value(s) for s in states])
    tail = agent.value(states[5])
    returns = discounted_returns(rewards, agent.settings["gamma"], tail)
    assert moved["critic_error"] == pytest.approx(np.mean(values - returns), rel=1e-9)
    assert moved["critic_abs_error"] == pytest.approx(np.mean(np.abs(values - returns)), rel=1e-9)
    norms = agent.layer_norms()
    assert moved["critic_output_norm"] == norms["critic_output"] > 0
    assert probe.diagnose(agent, 7, states, rewards, states[0], True) == {}, "not a 2nd trial"


def test_agents_without_the_networks_give_what_they_have() -> None:
    states = np.zeros((5, 2))
    qac = felis.Agent("replaying-qac", 2, 1, seed=0)
    out = NetworkProbe(1, 30.0).diagnose(qac, 1, states, [0.0] * 5, states[0], True)
    assert "saturation" in out and "critic_error" not in out, "Q(s, a) has no V(s)"
    olpomdp = felis.Agent("olpomdp", 2, 1, seed=0)
    out = NetworkProbe(1, math.nan).diagnose(olpomdp, 1, states, [0.0] * 5, states[0], True)
    assert set(out) == {"actor_hidden_norm", "actor_output_norm"}


def test_replay_sums_average_over_learn_calls() -> None:
    sums = ReplaySums()
    base = {"mean_ln_product": -1.0, "mean_first_capped": 2.0, "trial_end_share": 0.5}
    sums.add(
        {**base, "replays": 10, "capped_replay_share": 0.2, "mean_age": 5.0, "newest_share": 0.0}
    )
    sums.add(
        {
            **base,
            "replays": 30,
            "capped_replay_share": 0.0,
            "mean_age": 9.0,
            "newest_share": 0.1,
            "mean_first_capped": 0.0,
        }
    )
    sums.add({"replays": 0})
    means = sums.means()
    assert means["mean_age"] == pytest.approx((50 + 270) / 40)
    assert means["capped_replay_share"] == pytest.approx(2 / 40)
    assert means["mean_first_capped"] == pytest.approx(2.0), "over the capped replays alone"
    assert means["newest_share"] == pytest.approx(3 / 40)
    assert math.isnan(ReplaySums().means()["mean_age"])


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_diagnostics_csv_is_written_and_rolled_back_like_trials_csv(tmp_path: Path) -> None:
    def train(run_dir: Path, steps: int) -> felis.TrainResult:
        return felis.train(
            steps=steps,
            run_dir=run_dir,
            settings=FAST,
            diagnose_every=2,
            checkpoint_minutes=0.05,
            tensorboard=False,
        )

    train(tmp_path / "ref", 2600)
    ref = read(tmp_path / "ref" / "diagnostics.csv")
    assert list(ref[0]) == list(DIAGNOSTIC_COLUMNS)
    assert [r["trial"] for r in ref] == [r["trial"] for r in read(tmp_path / "ref" / "trials.csv")]
    for row in ref:
        diagnosed = int(row["trial"]) % 2 == 0
        assert all((row[c] != "") == diagnosed for c in NETWORK_COLUMNS if c != "policy_drift")
        assert 0 < float(row["mean_age"]) < 2000 and 0 <= float(row["newest_share"]) <= 1
    assert ref[3]["policy_drift"] != "" and ref[1]["policy_drift"] == ""
    # Stopped mid-trial and resumed: the same rows, the rolled-back ones written again.
    train(tmp_path / "run", 1234)
    felis.resume(tmp_path / "run", steps=2600)
    assert read(tmp_path / "run" / "diagnostics.csv") == ref


def test_a_run_from_before_the_diagnostics_resumes_without_them(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    felis.train(
        steps=600, run_dir=run_dir, settings=FAST, checkpoint_minutes=0.05, tensorboard=False
    )
    (run_dir / "diagnostics.csv").unlink()
    felis.resume(run_dir, steps=1200)
    assert not (run_dir / "diagnostics.csv").exists()


def test_the_runner_keeps_states_only_for_the_trials_it_diagnoses() -> None:
    rng = np.random.default_rng(1)
    env = FunctionEnv(
        lambda: rng.normal(size=2),
        lambda a: (rng.normal(size=2), -float(a[0] ** 2), False, True),
        control_period=0.01,
    )
    runner = Runner(env, felis.Agent("replaying-bac", 2, 1, seed=0, **FAST), diagnose_every=3)
    kept = []
    for _ in range(7):  # one-step trials
        kept.append(runner._states is not None)
        runner.run(1)
    assert kept == [True, False, True, False, False, True, False]


def test_plot_draws_the_diagnostics_against_robot_hours(tmp_path: Path) -> None:
    from felis.cli import main
    from felis.plots import DIAGNOSTICS, learning_curves

    run_dir = tmp_path / "run"
    felis.train(steps=2000, run_dir=run_dir, settings=FAST, diagnose_every=2, tensorboard=False)
    out = tmp_path / "diagnostics.png"
    assert main(["plot", str(run_dir), "--diagnostics", "-o", str(out), "--window", "2"]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    fig = learning_curves([run_dir], x="robot-hours", y=DIAGNOSTICS, window=2, diagnostics=True)
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_ylabel() for ax in shown][:2] == [
        "mean ln product (last term)",
        "share of replays capped",
    ]
    assert len(shown) == len(DIAGNOSTICS)
    rows = read(run_dir / "diagnostics.csv")
    # A network column: one point per diagnosed trial, at its robot hours.
    (line,) = shown[DIAGNOSTICS.index("critic_abs_error")].get_lines()
    hours = [float(r["robot_time"]) / 3600 for r in rows if r["critic_abs_error"]]
    np.testing.assert_allclose(line.get_xdata(), hours)
    assert len(hours) == len(rows) // 2
    # A per-trial CSV kept as the reports keep it (NAME.csv.gz, NAME-diagnostics.csv.gz beside
    # it) plots the same diagnostics, labelled as its trials; a diagnostics CSV plots as itself.
    for log, kept in (
        ("trials.csv", "pilot.csv.gz"),
        ("diagnostics.csv", "pilot-diagnostics.csv.gz"),
    ):
        (tmp_path / kept).write_bytes(gzip.compress((run_dir / log).read_bytes()))
    for source in ("pilot.csv.gz", "pilot-diagnostics.csv.gz"):
        again = learning_curves(
            [tmp_path / source, run_dir],
            x="robot-hours",
            y=["critic_abs_error"],
            window=2,
            diagnostics=True,
        )
        kept_line, run_line = again.axes[0].get_lines()
        np.testing.assert_array_equal(kept_line.get_ydata(), run_line.get_ydata())
        assert kept_line.get_label() == source.removesuffix(".csv.gz")
