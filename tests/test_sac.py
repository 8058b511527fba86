"""The Soft Actor-Critic learner (``"sac"``) in the Agent API, as SAC and as CrossQ
(``batch_norm = 1``): it learns Pendulum-v1 in seconds, runs are bit-identical from a seed and
from a checkpoint, and felis train gives it the environment's action bound."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import felis

# Small networks and rl-zoo3's Pendulum learning rate: a task a test can afford.
SMALL: dict[str, Any] = dict(
    actor_hidden=32,
    critic_hidden=32,
    batch_size=64,
    actor_lr=1e-3,
    critic_lr=1e-3,
    alpha_lr=1e-3,
    learning_starts=500,
    action_bound=2.0,
)


def _episodes(agent: felis.Agent, episodes: int, seed: int = 0) -> list[float]:
    env = gym.make("Pendulum-v1")
    returns = []
    obs, _ = env.reset(seed=seed)
    for _ in range(episodes):
        total, done = 0.0, False
        while not done:
            action = agent.act(obs)
            obs, reward, terminal, truncated, _ = env.step(action)
            agent.observe(float(reward), obs, terminal=terminal, truncated=truncated)
            agent.learn()
            total += float(reward)
            done = terminal or truncated
        returns.append(total)
        obs, _ = env.reset()
    env.close()
    return returns


def test_sac_learns_pendulum_in_seconds() -> None:
    agent = felis.Agent("sac", 3, 1, seed=0, **SMALL)
    returns = _episodes(agent, 40)
    # An untrained policy swings at about -1200; SAC holds the pendulum up (about -150).
    assert np.mean(returns[:3]) < -800
    assert np.mean(returns[-10:]) > -400, returns


#: CrossQ's settings of sac (the crossq preset's, at SMALL's sizes).
CROSSQ: dict[str, Any] = dict(batch_norm=1, adam_beta1=0.5, actor_every=3)


def test_crossq_learns_pendulum_in_seconds() -> None:
    agent = felis.Agent("sac", 3, 1, seed=1, **SMALL, **CROSSQ)
    returns = _episodes(agent, 40)
    assert np.mean(returns[:3]) < -800
    assert np.mean(returns[-10:]) > -400, returns


def _short_run(agent: felis.Agent, steps: int, rng: np.random.Generator) -> None:
    state = rng.normal(size=3)
    for t in range(steps):
        action = agent.act(state)
        next_state = np.tanh(state + 0.1 * np.append(action, [0.0, 0.0]))
        agent.observe(-float(state @ state), next_state, terminal=False, truncated=t % 50 == 49)
        agent.learn()
        state = rng.normal(size=3) if t % 50 == 49 else next_state


@pytest.mark.parametrize(
    "variant", [dict(dropout=0.1, layer_norm=1), CROSSQ], ids=["droq-like", "crossq"]
)
def test_same_seed_and_resume_are_bit_identical(tmp_path: Path, variant: dict[str, Any]) -> None:
    settings: dict[str, Any] = dict(SMALL, learning_starts=20, batch_size=8, **variant)
    a = felis.Agent("sac", 3, 1, seed=3, **settings)
    b = felis.Agent("sac", 3, 1, seed=3, **settings)
    _short_run(a, 120, np.random.default_rng(0))
    _short_run(b, 120, np.random.default_rng(0))
    a.save(tmp_path / "a.ckpt")
    b.save(tmp_path / "b.ckpt")
    assert (tmp_path / "a.ckpt").read_bytes() == (tmp_path / "b.ckpt").read_bytes()
    resumed = felis.Agent.load(tmp_path / "a.ckpt")
    _short_run(a, 80, np.random.default_rng(1))
    _short_run(resumed, 80, np.random.default_rng(1))
    a.save(tmp_path / "a2.ckpt")
    resumed.save(tmp_path / "r2.ckpt")
    assert (tmp_path / "a2.ckpt").read_bytes() == (tmp_path / "r2.ckpt").read_bytes()
    other = felis.Agent("sac", 3, 1, seed=4, **settings)
    _short_run(other, 120, np.random.default_rng(0))
    assert not np.array_equal(
        other.act(np.ones(3), explore=False), b.act(np.ones(3), explore=False)
    )


def test_the_update_ratio_and_time_budget() -> None:
    agent = felis.Agent("sac", 3, 1, seed=0, **dict(SMALL, learning_starts=10, updates_per_step=3))
    rng = np.random.default_rng(0)
    _short_run(agent, 9, rng)
    assert agent.replays_due == 0  # uniform actions until learning_starts
    _short_run(agent, 1, rng)
    assert agent.replays_due == 3
    assert agent.learn()["replays"] == 3
    assert agent.learn(max_replays=5)["replays"] == 5
    assert agent.learn(time_budget=0.0)["replays"] == 0
    actions = [agent.act(np.zeros(3), explore=False)[0] for _ in range(2)]
    assert actions[0] == actions[1] and abs(actions[0]) <= 2.0


def test_bad_input_and_settings_are_refused() -> None:
    agent = felis.Agent("sac", 3, 1, **SMALL)
    with pytest.raises(ValueError, match="state has 2 values"):
        agent.act(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        agent.act(np.array([0.0, np.nan, 0.0]))
    bad: dict[str, Any] = {
        "tau": 0.0,
        "layer_norm": 2,
        "hidden_layers": 0,
        "dropout": 1.0,
        "batch_norm": 0.5,
        "adam_beta1": 1.0,
    }
    for name, value in bad.items():
        with pytest.raises(ValueError, match=name):
            felis.Agent("sac", 3, 1, **dict[str, Any]({name: value}))
    with pytest.raises(ValueError, match="not a setting of sac"):
        felis.Agent("sac", 3, 1, **dict[str, Any](c0=30))


@pytest.mark.parametrize(
    ("name", "value", "range_"),
    [
        ("action_bound", 1e39, "a number > 0 and at most 1e6"),  # every action refused inside
        ("initial_alpha", 1e50, "from 1e-6 to 1e6"),  # diverged at the first update
        ("actor_lr", 1e-300, "from 1e-8 to 1"),  # 0 in f32: no step at all
        ("tau", 1e-300, "from 1e-6 to 1"),
        ("dropout", 1 - 1e-12, "from 0 to 0.99"),  # 1 in f32
        ("adam_beta1", 1 - 1e-12, "from 0 to 0.999"),
        ("gamma", 1 - 1e-9, "rounds to 1 in f32"),  # a gamma the f64 learners take
    ],
)
def test_settings_past_f32_are_refused_at_construction_with_their_range(
    name: str, value: float, range_: str
) -> None:
    with pytest.raises(ValueError, match=f"{name}.*{re.escape(range_)}"):
        felis.Agent("sac", 3, 1, **dict[str, Any]({name: value}))


def test_train_gives_sac_the_environments_action_bound(tmp_path: Path) -> None:
    run = tmp_path / "sac-pendulum"
    settings = dict(SMALL)
    del settings["action_bound"]
    config = felis.Config(algorithm="sac", env="Pendulum-v1", steps=600, settings=settings)
    result = felis.train(config, run_dir=run, progress="none")
    # felis.envs.make scales Pendulum's torque onto +-30, the paper's units.
    assert result.agent.settings["action_bound"] == 30.0
    assert "action_bound = 30.0" in (run / "config.toml").read_text()
    assert felis.evaluate(run, trials=1).trials[0].steps == 200
