"""The replay engine's options past the paper, through the Agent API: off at their defaults,
effective when set, and resumed exactly from a checkpoint."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest
from reach import SMALL, train

import felis

if TYPE_CHECKING:
    from felis._core import AlgorithmName

REPLAYING: list[AlgorithmName] = ["replaying-bac", "olpomdp", "replaying-qac"]
#: every option on at once, at values that change a short run
OPTIONS: dict[str, Any] = {
    "step_halflife": 50.0,
    "target_tau": 0.05,
    "actor_replay_share": 0.3,
    "weight_decay": 1e-3,
    "weight_decay_start": 100.0,
    "mean_penalty": 1.0,
    "mean_bound": 0.5,
}


def agent(algorithm: AlgorithmName, **options: Any) -> felis.Agent:
    return felis.Agent(algorithm, 1, 1, seed=3, **{**SMALL[algorithm], **options})


def all_options(algorithm: AlgorithmName) -> dict[str, Any]:
    """The options of `OPTIONS` that `algorithm` has."""
    return {k: v for k, v in OPTIONS.items() if k in felis.default_settings(algorithm)}


def learned(a: felis.Agent) -> np.ndarray:
    """The policy's parameters and the mean actions at a few states."""
    weights = [np.ravel(a.policy_parameters()[layer]) for layer in ("hidden", "output")]
    means = [a.act(np.array([x]), explore=False) for x in (-1.0, 0.2, 1.5)]
    return np.concatenate(weights + means)


@pytest.mark.parametrize("algorithm", REPLAYING)
def test_the_options_resume_exactly(algorithm: AlgorithmName, tmp_path: Path) -> None:
    # Two halves of one run (the task restarts between them in both), with and without a
    # save and load between them.
    options = all_options(algorithm)
    assert "step_halflife" in options and ("target_tau" in options) == (algorithm != "olpomdp")
    whole, half = agent(algorithm, **options), agent(algorithm, **options)
    train(whole, 200, seed=1)
    train(half, 200, seed=1)
    half.save(tmp_path / "agent.ckpt")
    resumed = felis.Agent.load(tmp_path / "agent.ckpt")
    assert resumed.settings == whole.settings and resumed.to_bytes() == half.to_bytes()
    train(whole, 200, seed=2)
    train(resumed, 200, seed=2)
    assert resumed.to_bytes() == whole.to_bytes()
    # ... and the options changed the run.
    plain = agent(algorithm)
    train(plain, 200, seed=1)
    train(plain, 200, seed=2)
    assert not np.array_equal(learned(plain), learned(whole))


@pytest.mark.parametrize("algorithm", REPLAYING)
def test_a_halflife_longer_than_any_run_is_the_constant_step_learner(
    algorithm: AlgorithmName,
) -> None:
    # H / (H + n) rounds to exactly 1 for H = 1e30 and any n a run reaches: every step is the
    # paper's. A halflife of 100 replays makes the steps smaller and the run another.
    constant = agent(algorithm)
    endless = agent(algorithm, step_halflife=1e30)
    short = agent(algorithm, step_halflife=100.0)
    for a in (constant, endless, short):
        train(a, 300)
    np.testing.assert_array_equal(learned(endless), learned(constant))
    assert not np.array_equal(learned(short), learned(constant))


@pytest.mark.parametrize("algorithm", REPLAYING)
def test_a_late_decay_start_is_the_constant_step_learner_until_it_starts(
    algorithm: AlgorithmName,
) -> None:
    # With n0 beyond every replay of the run the decrease never starts: the paper's steps,
    # bit for bit. With n0 inside the run the steps after it shrink and the run differs.
    constant = agent(algorithm)
    never = agent(algorithm, step_halflife=100.0, step_decay_start=1e12)
    inside = agent(algorithm, step_halflife=100.0, step_decay_start=200.0)
    from_start = agent(algorithm, step_halflife=100.0)
    for a in (constant, never, inside, from_start):
        train(a, 300)
    np.testing.assert_array_equal(learned(never), learned(constant))
    assert not np.array_equal(learned(inside), learned(constant))
    assert not np.array_equal(learned(inside), learned(from_start))


@pytest.mark.parametrize("algorithm", ["replaying-bac", "replaying-qac"])
def test_a_target_critic_changes_the_run_and_tau_1_is_the_paper(
    algorithm: AlgorithmName,
) -> None:
    paper, explicit = agent(algorithm), agent(algorithm, target_tau=1.0)
    slow = agent(algorithm, target_tau=0.01)
    for a in (paper, explicit, slow):
        train(a, 300)
    assert paper.to_bytes() == explicit.to_bytes()
    assert not np.array_equal(learned(slow), learned(paper))


@pytest.mark.parametrize("algorithm", ["replaying-bac", "replaying-qac"])
def test_an_actor_on_a_share_of_the_replays_moves_less_often(algorithm: AlgorithmName) -> None:
    # A share of 1/3: of replays 0, 1, 2 only the third steps the actor; each steps the critic.
    a = agent(algorithm, actor_replay_share=1 / 3, c0=0)
    train(a, 40)
    moved = []
    for _ in range(3):
        actor, norms = learned(a), a.layer_norms()
        a.learn(max_replays=1)
        critic_moved = a.layer_norms()["critic_output"] != norms["critic_output"]
        moved.append((not np.array_equal(learned(a), actor), critic_moved))
    assert moved == [(False, True), (False, True), (True, True)]


def test_a_format_2_checkpoint_loads_with_every_option_off() -> None:
    # Written by felis before the options existed (format 2), after 300 steps of a made-up task.
    data = Path(__file__).resolve().parents[1] / "crates/felis-core/tests/data"
    for algorithm in REPLAYING:
        old = felis.Agent.load(data / f"{algorithm}-format2-300.ckpt")
        assert (old.algorithm, old.steps) == (algorithm, 300)
        paper = felis.default_settings(algorithm)
        assert {k: old.settings[k] for k in all_options(algorithm)} == {
            k: paper[k] for k in all_options(algorithm)
        }
        again = old.to_bytes()
        current = felis.Agent(algorithm, 2, 1).to_bytes()[8:12]  # this felis's format
        assert again[8:12] == current != (2).to_bytes(4, "little"), "saved in this felis's format"
        assert felis.Agent.from_bytes(again).to_bytes() == again


@pytest.mark.parametrize("algorithm", REPLAYING)
def test_weight_decay_keeps_the_policys_weights_smaller(algorithm: AlgorithmName) -> None:
    # 1 - 1e-300 f rounds to exactly 1: the decay's path, taken on every replay, leaves the
    # paper's learner as it is, bit for bit. A decay changes the run and the policy's weights
    # end smaller than without it.
    plain, negligible = agent(algorithm), agent(algorithm, weight_decay=1e-300)
    decaying = agent(algorithm, weight_decay=1e-2)
    for a in (plain, negligible, decaying):
        train(a, 300)
    np.testing.assert_array_equal(learned(negligible), learned(plain))

    def norm(a: felis.Agent) -> float:
        weights = [np.ravel(a.policy_parameters()[layer]) for layer in ("hidden", "output")]
        return float(np.sum(np.square(np.concatenate(weights))))

    assert norm(decaying) < 0.9 * norm(plain)


@pytest.mark.parametrize("algorithm", REPLAYING)
def test_a_weight_decay_start_past_the_run_is_the_plain_learner(
    algorithm: AlgorithmName,
) -> None:
    # With n_w beyond every replay of the run the decay never starts: the paper's learner, bit
    # for bit. With n_w inside the run, the replays after it decay and the run differs both
    # from the plain learner and from the decay from the first replay.
    plain = agent(algorithm)
    never = agent(algorithm, weight_decay=1e-2, weight_decay_start=1e12)
    inside = agent(algorithm, weight_decay=1e-2, weight_decay_start=200.0)
    from_start = agent(algorithm, weight_decay=1e-2)
    for a in (plain, never, inside, from_start):
        train(a, 300)
    np.testing.assert_array_equal(learned(never), learned(plain))
    assert not np.array_equal(learned(inside), learned(plain))
    assert not np.array_equal(learned(inside), learned(from_start))
    with pytest.raises(ValueError, match=r"weight_decay_start must be a finite number >= 0"):
        agent(algorithm, weight_decay_start=-1.0)


@pytest.mark.parametrize("algorithm", REPLAYING)
def test_mean_penalty_holds_the_policys_mean_near_its_bound(algorithm: AlgorithmName) -> None:
    # This task's means stay far inside the default bound (30): with the penalty on, the run
    # is the paper's, bit for bit. Past a bound of 0.1 the penalty pulls the means back.
    plain, idle = agent(algorithm), agent(algorithm, mean_penalty=10.0)
    free = agent(algorithm, mean_bound=0.1)
    held = agent(algorithm, mean_bound=0.1, mean_penalty=10.0)
    for a in (plain, idle, free, held):
        train(a, 300)
    np.testing.assert_array_equal(learned(idle), learned(plain))

    def past_bound(a: felis.Agent) -> float:
        means = [a.act(np.array([x]), explore=False) for x in np.linspace(-2.0, 2.0, 9)]
        return float(np.sum(np.maximum(np.abs(np.concatenate(means)) - 0.1, 0.0)))

    assert past_bound(free) > 0.0
    assert past_bound(held) < 0.5 * past_bound(free)


def test_a_bad_mean_bound_is_refused_with_its_range() -> None:
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match=r"mean_bound must be a finite number > 0"):
            agent("replaying-bac", mean_bound=bad)


def test_a_bad_weight_decay_is_refused_with_its_range() -> None:
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match=r"weight_decay must be in \[0, 1\)"):
            agent("replaying-bac", weight_decay=bad)
