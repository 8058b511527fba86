"""The agent API: learning, determinism, checkpoints and bad input."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
from reach import SMALL, STEPS, Reach, evaluate, train

import felis

if TYPE_CHECKING:
    from felis._core import AlgorithmName

ALGORITHMS: list[AlgorithmName] = ["bac", "replaying-bac", "olpomdp", "replaying-qac"]


def small_agent(algorithm: AlgorithmName, seed: int = 0) -> felis.Agent:
    return felis.Agent(algorithm, 1, 1, seed=seed, **SMALL[algorithm])


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_each_learner_improves_the_small_task(algorithm: AlgorithmName) -> None:
    agent = small_agent(algorithm)
    untrained = evaluate(agent)
    # The output layer starts at 0: mu = 0, the point never moves, about -0.5 per step.
    assert untrained < -0.4
    train(agent, STEPS[algorithm])
    trained = evaluate(agent)
    assert trained > -0.2, f"{algorithm}: {untrained:.3f} -> {trained:.3f}"


def test_explore_false_is_the_mean_and_records_nothing() -> None:
    agent = felis.Agent("replaying-bac", 3, 2, seed=1)
    state = np.array([0.1, -0.2, 0.3])
    mean = agent.act(state, explore=False)
    assert mean.dtype == np.float64 and mean.shape == (2,)
    np.testing.assert_array_equal(mean, agent.act(state, explore=False))
    with pytest.raises(RuntimeError, match="observe"):
        agent.observe(0.0, state, False, False)
    draws = np.array([agent.act(state) - mean for _ in range(1) if True])
    assert draws.shape == (1, 2)
    agent.observe(0.0, state, False, False)
    assert agent.steps == 1 and agent.database_len == 1


def test_exploration_has_the_policys_sigma() -> None:
    agent = felis.Agent("replaying-bac", 2, 3, seed=2, sigma=5.0)
    state = np.zeros(2)
    noise = []
    for _ in range(4000):
        noise.append(agent.act(state) - agent.act(state, explore=False))
        agent.observe(0.0, state, False, False)
    std = np.std(noise)
    assert abs(std - 5.0) < 0.15, std


def run(agent: felis.Agent, steps: int, seed: int = 5) -> list[np.ndarray]:
    env = Reach(seed)
    state, actions = env.reset(), []
    for _ in range(steps):
        action = agent.act(state)
        actions.append(action)
        next_state, reward, done = env.step(action)
        agent.observe(reward, next_state, False, done)
        agent.learn()
        state = env.reset() if done else next_state
    return actions


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_same_seed_gives_bit_identical_runs(algorithm: AlgorithmName) -> None:
    a, b, c = small_agent(algorithm, 3), small_agent(algorithm, 3), small_agent(algorithm, 4)
    run_a, run_b, run_c = run(a, 500), run(b, 500), run(c, 500)
    np.testing.assert_array_equal(np.array(run_a), np.array(run_b))
    assert a.to_bytes() == b.to_bytes()
    assert not np.array_equal(np.array(run_a), np.array(run_c))


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_resumed_checkpoint_continues_exactly(algorithm: AlgorithmName, tmp_path: Path) -> None:
    whole = small_agent(algorithm, 7)
    half = small_agent(algorithm, 7)
    env_whole, env_half = Reach(9), Reach(9)

    # One uninterrupted run of 600 steps; another stopped at 300 (mid-trial, with an action in
    # flight), saved, loaded, and continued.
    def steps(agent, env, state, n, stop_after_act=False):
        for i in range(n):
            action = agent.act(state)
            if stop_after_act and i == n - 1:
                return state, action
            next_state, reward, done = env.step(action)
            agent.observe(reward, next_state, False, done)
            agent.learn()
            state = env.reset() if done else next_state
        return state, None

    s_whole, _ = steps(whole, env_whole, env_whole.reset(), 600)
    s_half, action = steps(half, env_half, env_half.reset(), 301, stop_after_act=True)
    half.save(tmp_path / "agent.ckpt")
    resumed = felis.Agent.load(tmp_path / "agent.ckpt")
    assert resumed.steps == half.steps and resumed.trials == half.trials
    next_state, reward, done = env_half.step(action)
    resumed.observe(reward, next_state, False, done)
    resumed.learn()
    state = env_half.reset() if done else next_state
    steps(resumed, env_half, state, 299)
    assert resumed.to_bytes() == whole.to_bytes()
    np.testing.assert_array_equal(
        resumed.policy_parameters()["hidden"], whole.policy_parameters()["hidden"]
    )


def test_pickle_round_trip() -> None:
    import pickle

    agent = small_agent("replaying-bac")
    train(agent, 200)
    copy = pickle.loads(pickle.dumps(agent))
    assert copy.to_bytes() == agent.to_bytes()


def test_learn_reports_its_diagnostics() -> None:
    agent = felis.Agent("replaying-bac", 1, 1, seed=0, c0=30, c1=0.3)
    assert agent.learn()["replays"] == 0, "an empty database has nothing to replay"
    train(agent, 200)
    assert agent.replays_due == 30
    stats = agent.learn()
    assert stats["replays"] == 30
    stats = agent.learn(max_replays=5000)
    assert stats["replays"] == 5000
    assert 8.0 < stats["mean_k"] < 10.0, "K ~ Geom(0.9) has mean 9"
    assert 1.0 <= stats["mean_terms"] <= stats["mean_k"] + 1.0
    assert 0.0 <= stats["capped_share"] <= 1.0
    assert stats["mean_abs_d"] > 0.0
    means = ["mean_k", "mean_terms", "capped_share", "mean_abs_d", "mean_ln_product"]
    shares = ["capped_replay_share", "mean_first_capped", "mean_age", "trial_end_share"]
    empty = {"replays": 0, **dict.fromkeys([*means, *shares, "newest_share"], 0.0)}
    assert felis.Agent("bac", 1, 1).learn() == empty


def test_time_budget_stops_replaying_early() -> None:
    agent = felis.Agent("replaying-bac", 31, 6, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(100):
        agent.act(rng.normal(size=31))
        agent.observe(0.0, rng.normal(size=31), False, False)
    assert agent.learn(max_replays=10**9, time_budget=0.0)["replays"] == 0
    started = time.perf_counter()
    stats = agent.learn(max_replays=10**9, time_budget=0.05)
    assert 0 < stats["replays"] < 10**9
    assert time.perf_counter() - started < 5.0


def test_learn_releases_the_gil() -> None:
    # While learn() runs with the GIL released, another thread can run Python code and finds the
    # agent busy (PyO3 refuses a second borrow). With the GIL held it could not run at all.
    agent = felis.Agent("replaying-bac", 31, 6, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(100):
        agent.act(rng.normal(size=31))
        agent.observe(0.0, rng.normal(size=31), False, False)
    started = threading.Event()

    def work() -> None:
        started.set()
        agent.learn(max_replays=10**9, time_budget=1.0)

    thread = threading.Thread(target=work)
    thread.start()
    started.wait()
    saw_busy = False
    while thread.is_alive() and not saw_busy:
        try:
            agent.steps  # noqa: B018
        except RuntimeError as e:
            saw_busy = "borrow" in str(e)
    thread.join()
    assert saw_busy


def test_default_settings_are_the_papers() -> None:
    r = felis.default_settings("replaying-bac")
    assert (r["actor_hidden"], r["critic_hidden"], r["sigma"]) == (80, 160, 5.0)
    assert (r["beta_theta"], r["beta_v"], r["database_size"]) == (2.1e-5, 2.1e-5, 30_000)
    assert (r["gamma"], r["alpha"], r["rho"], r["c0"], r["c1"]) == (0.99, 0.99, 0.9, 30, 0.3)
    b = felis.default_settings("bac")
    assert (b["beta_theta"], b["beta_v"], b["gamma"], b["lambda"]) == (5e-5, 5e-5, 0.99, 0.9)
    assert "lambda" not in r
    assert felis.Agent("replaying-bac", 31, 6).settings == r
    assert sorted(felis.algorithms()) == sorted([*ALGORITHMS, "sac"])


# ---------------------------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"sigma": 0.0}, "sigma"),
        ({"sigma": -1.0}, "sigma"),
        ({"rho": 1.0}, "rho"),
        ({"rho": -0.5}, "rho"),
        ({"b": 1.0}, "b must"),
        ({"database_size": 0}, "database_size"),
        ({"database_size": 10.5}, "database_size"),
        ({"c0": -1}, "c0"),
        ({"beta_theta": float("nan")}, "beta_theta"),
        ({"lambda_": 0.9}, "rho"),
        ({"speed": 1.0}, "not a setting"),
    ],
)
def test_nonsensical_settings_are_refused(settings: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        felis.Agent("replaying-bac", 3, 2, **settings)


def test_unknown_algorithm_and_sizes_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown algorithm 'ppo'"):
        felis.Agent("ppo", 3, 2)  # type: ignore[arg-type]  # a bad name on purpose
    with pytest.raises(ValueError, match="obs_dim"):
        felis.Agent("bac", 0, 2)
    with pytest.raises(ValueError, match="seed"):
        felis.Agent("bac", 3, 2, seed=-1)
    with pytest.raises(TypeError, match="number"):
        felis.Agent("bac", 3, 2, sigma="big")  # type: ignore[arg-type]  # on purpose


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_bad_states_and_rewards_raise_and_leave_the_agent_intact(algorithm: AlgorithmName) -> None:
    agent = felis.Agent(algorithm, 3, 2, seed=0)
    before = agent.to_bytes()
    good = np.array([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="3"):
        agent.act(np.zeros(4))
    with pytest.raises(ValueError, match="1-D"):
        agent.act(np.zeros((1, 3)))
    with pytest.raises(TypeError, match="dtype"):
        agent.act(np.zeros(3, dtype=bool))
    with pytest.raises(TypeError):
        agent.act("state")
    with pytest.raises(ValueError, match="finite"):
        agent.act(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="finite"):
        agent.act(np.array([0.0, np.inf, 0.0]))
    assert agent.to_bytes() == before, "refused input must change nothing"
    agent.act(good)
    with pytest.raises(RuntimeError, match="twice"):
        agent.act(good)
    with pytest.raises(ValueError, match="finite"):
        agent.observe(float("nan"), good, False, False)
    with pytest.raises(ValueError, match="finite"):
        agent.observe(0.0, np.array([np.inf, 0.0, 0.0]), False, False)
    with pytest.raises(ValueError):
        agent.observe(0.0, np.zeros(2), False, False)
    agent.observe(1.0, good, False, False)  # the transition in flight survived the refusals
    assert agent.steps == 1
    agent.learn()
    with pytest.raises(ValueError, match="max_replays"):
        agent.learn(max_replays=-1)
    with pytest.raises(ValueError, match="time_budget"):
        agent.learn(time_budget=-1.0)
    with pytest.raises(ValueError, match="time_budget"):
        agent.learn(time_budget=float("nan"))


def test_float32_and_lists_are_accepted() -> None:
    agent = felis.Agent("bac", 3, 1, seed=0)
    s64 = np.array([0.5, -0.25, 0.125])
    mean = agent.act(s64, explore=False)
    np.testing.assert_array_equal(agent.act(s64.astype(np.float32), explore=False), mean)
    np.testing.assert_array_equal(agent.act([0.5, -0.25, 0.125], explore=False), mean)
    np.testing.assert_array_equal(
        agent.act(np.array([9, 0.5, 1, -0.25, 2, 0.125])[1::2], explore=False), mean
    )


def test_divergence_is_reported() -> None:
    agent = felis.Agent("bac", 1, 1, seed=0, beta_theta=1e30, beta_v=1e30)
    with pytest.raises(felis.DivergenceError, match="diverged"):
        for _ in range(100):
            agent.act(np.array([1.0]))
            agent.observe(1e300, np.array([1.0]), False, False)


def test_corrupt_and_foreign_checkpoints_are_refused(tmp_path: Path) -> None:
    agent = small_agent("replaying-bac")
    train(agent, 100)
    path = tmp_path / "agent.ckpt"
    agent.save(path)
    data = path.read_bytes()
    cases = {
        "truncated": data[: len(data) // 2],
        "flipped": data[:100] + bytes([data[100] ^ 1]) + data[101:],
        "foreign": b"\x89PNG\r\n\x1a\n" + bytes(64),
        "empty": b"",
    }
    for name, bad in cases.items():
        p = tmp_path / f"{name}.ckpt"
        p.write_bytes(bad)
        with pytest.raises(felis.CheckpointError) as info:
            felis.Agent.load(p)
        assert "checkpoint" in str(info.value), name
    with pytest.raises(OSError, match="cannot read"):
        felis.Agent.load(tmp_path / "missing.ckpt")
    with pytest.raises(felis.CheckpointError):
        felis.Agent.from_bytes(data[:-1])
    assert felis.Agent.load(path).to_bytes() == data


SAVER = """
import sys, numpy as np, felis
agent = felis.Agent("replaying-bac", 31, 6, seed=1)
rng = np.random.default_rng(0)
for _ in range(20000):
    agent.act(rng.normal(size=31))
    agent.observe(0.0, rng.normal(size=31), False, False)
print("ready", flush=True)
while True:
    agent.save(sys.argv[1])
"""


def _temporaries(folder: Path) -> list[str]:
    """The temporary files of checkpoint writes under way (or cut short) in `folder`."""
    return [p for p in os.listdir(folder) if "agent.ckpt.tmp" in p]


@pytest.mark.slow
def test_a_killed_save_leaves_the_previous_checkpoint_whole(tmp_path: Path) -> None:
    path = tmp_path / "agent.ckpt"
    small_agent("replaying-bac").save(path)
    # A kill between two writes would prove nothing: kill the moment a write's temporary file
    # exists, and try again (rarely needed) if that write still got to its rename.
    for _ in range(5):
        saver = subprocess.Popen(
            [sys.executable, "-c", SAVER, str(path)], stdout=subprocess.PIPE, text=True
        )
        assert saver.stdout is not None  # stdout=PIPE
        try:
            assert saver.stdout.readline().strip() == "ready"
            for _ in range(3):  # loads while the saver writes: never a partial file
                time.sleep(0.1)
                felis.Agent.load(path)
            deadline = time.monotonic() + 30
            while not _temporaries(tmp_path) and time.monotonic() < deadline:
                pass
            saver.send_signal(signal.SIGKILL)
            saver.wait()
        finally:
            if saver.poll() is None:
                saver.kill()
                saver.wait()
            saver.stdout.close()
        if _temporaries(tmp_path):
            break
    else:
        pytest.fail("no kill in 5 landed during a checkpoint write")
    assert saver.returncode == -signal.SIGKILL
    loaded = felis.Agent.load(path)  # the previous checkpoint, whole
    assert loaded.steps in (0, 20000)
    leftovers = [p for p in os.listdir(tmp_path) if p != "agent.ckpt"]
    assert leftovers == _temporaries(tmp_path), "nothing but the cut write's temporary file"
    small_agent("replaying-bac").save(path)
    assert os.listdir(tmp_path) == ["agent.ckpt"], "the next save removed the cut one's file"


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_acting_from_another_state_ends_the_trial_as_a_truncation(algorithm: AlgorithmName) -> None:
    # The state after a transition is not where the next act() starts (an evaluation in between,
    # a reset without `truncated`): felis records it exactly as if the trial had been truncated.
    cut, truncated = small_agent(algorithm, 5), small_agent(algorithm, 5)
    s0, s1, elsewhere = np.array([0.5]), np.array([0.4]), np.array([-0.9])
    for agent, flag in ((cut, False), (truncated, True)):
        for _ in range(3):
            agent.act(s0)
            agent.observe(-0.5, s0, False, False)
        agent.act(s0)
        agent.observe(-0.4, s1, False, flag)
        agent.act(elsewhere)
        agent.observe(-0.9, elsewhere, False, False)
        agent.learn()
    assert cut.trials == truncated.trials == 1
    assert cut.to_bytes() == truncated.to_bytes()


def test_sizes_that_cannot_be_allocated_are_refused() -> None:
    with pytest.raises(ValueError, match="parameters"):
        felis.Agent("bac", 10**10, 1)
    with pytest.raises(ValueError, match="parameters"):
        felis.Agent("replaying-bac", 31, 6, actor_hidden=10**11)


def test_value_needs_a_critic_of_the_state() -> None:
    assert np.isfinite(felis.Agent("bac", 3, 2).value(np.zeros(3)))
    for algorithm in ("olpomdp", "replaying-qac"):
        with pytest.raises(RuntimeError, match="critic"):
            felis.Agent(algorithm, 3, 2).value(np.zeros(3))


def test_a_checkpoint_of_the_first_format_says_what_it_is_and_what_to_do() -> None:
    # Written by felis when checkpoints stored the settings by position (format 1).
    old = Path(__file__).resolve().parents[1] / "crates/felis-core/tests/data/bac-format1.ckpt"
    with pytest.raises(felis.CheckpointError, match="format 1.*by position.*load it with"):
        felis.Agent.load(old)


def collect(agent: felis.Agent, steps: int, *, terminal: bool) -> None:
    """``steps`` transitions without learning: one-step trials, or one trial going on."""
    rng = np.random.default_rng(4)
    state = rng.normal(size=agent.obs_dim)
    for _ in range(steps):
        agent.act(state)
        state = rng.normal(size=agent.obs_dim)
        agent.observe(float(rng.normal()), state, terminal, False)


def test_learn_stats_count_early_stops_ages_and_products() -> None:
    # One replay per call: mean_k is its K and mean_age its age, so each stop is known.
    for terminal in (True, False):
        agent = felis.Agent("replaying-bac", 2, 1, seed=3, rho=0.6, database_size=50)
        collect(agent, 40, terminal=terminal)
        first = agent.learn(max_replays=1)
        # The policy has not changed since the data was drawn: every ratio is exactly 1.
        assert (first["mean_ln_product"], first["capped_share"]) == (0.0, 0.0)
        ages, stops = [], 0.0
        for _ in range(400):
            s = agent.learn(max_replays=1)
            k, age = s["mean_k"], s["mean_age"]
            ages.append(age)
            if terminal:  # every tuple ends its trial: a sum with K >= 1 stops there
                assert s["mean_terms"] == 1 and s["trial_end_share"] == (k >= 1)
                assert s["newest_share"] == 0
            else:  # one trial: the sum from tuple newest - age stops at the newest if K > age
                assert s["mean_terms"] == min(k, age) + 1
                assert s["newest_share"] == (k > age) and s["trial_end_share"] == 0
            stops += s["trial_end_share"] + s["newest_share"]
        assert set(ages) <= set(range(40)) and abs(np.mean(ages) - 19.5) < 2.0
        assert stops > 5, "the cases stopped early were exercised"
    # Several replays per call: shares and means over them.
    s = agent.learn(max_replays=200)
    assert s["replays"] == 200 and 0 < s["newest_share"] < 1 and 10 < s["mean_age"] < 30


def test_capped_replays_and_the_first_capped_term() -> None:
    # A policy moved far from the one that drew the data: most products pass b.
    agent = felis.Agent(
        "replaying-bac",
        2,
        1,
        seed=3,
        rho=0.9,
        database_size=500,
        b=1.05,
        sigma=1.0,
        beta_theta=1e-2,
    )
    collect(agent, 300, terminal=False)
    agent.learn(max_replays=2000)  # moves the actor
    s = agent.learn(max_replays=2000)
    assert 0 < s["capped_replay_share"] <= 1
    # Each capped replay has at least one capped term, its first at an index it summed.
    assert s["capped_share"] * s["mean_terms"] >= s["capped_replay_share"]
    assert 0 <= s["mean_first_capped"] < s["mean_terms"] / s["capped_replay_share"]
    assert np.isfinite(s["mean_ln_product"]) and s["mean_ln_product"] != 0.0


def test_batched_reads_of_the_networks() -> None:
    agent = small_agent("replaying-bac")
    train(agent, 300)
    states = np.array([[0.3], [-0.7], [1.2]])
    mu = agent.mean_actions(states)
    assert mu.shape == (3, 1)
    for row, s in zip(mu, states, strict=True):
        np.testing.assert_array_equal(row, agent.act(s, explore=False))
    values = agent.values(states)
    assert list(values) == [agent.value(s) for s in states]
    norms = agent.layer_norms()
    hidden = agent.policy_parameters()["hidden"]
    assert norms["actor_hidden"] == pytest.approx(np.linalg.norm(hidden), rel=1e-12)
    assert set(norms) == {"actor_hidden", "actor_output", "critic_hidden", "critic_output"}
    with pytest.raises(ValueError, match="obs_dim"):
        agent.values(np.zeros((2, 3)))
