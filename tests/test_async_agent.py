"""The agent's asynchronous mode (``start_learning``): every algorithm acts from the newest policy
its learner thread published while the thread learns, counts its updates, and saves and loads as
an inline agent does; ``learn`` reports the thread's updates."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest
from reach import Reach

import felis

if TYPE_CHECKING:
    from felis._core import AlgorithmName

# Small networks, and SAC (with CrossQ's and DroQ's options) updating from its 50th step.
CASES: dict[str, tuple[AlgorithmName, dict[str, Any]]] = {
    "bac": ("bac", dict(actor_hidden=8, critic_hidden=8)),
    "replaying-bac": ("replaying-bac", dict(actor_hidden=8, critic_hidden=8, c0=5)),
    "olpomdp": ("olpomdp", dict(actor_hidden=8, c0=5)),
    "replaying-qac": ("replaying-qac", dict(actor_hidden=8, critic_hidden=8, c0=5)),
    "sac": ("sac", dict(actor_hidden=16, critic_hidden=16, batch_size=16, learning_starts=50)),
    "crossq": (
        "sac",
        dict(actor_hidden=16, critic_hidden=16, batch_size=16, learning_starts=50, batch_norm=1),
    ),
    "droq": (
        "sac",
        dict(actor_hidden=16, critic_hidden=16, batch_size=16, learning_starts=50, dropout=0.01),
    ),
}
STEPS = 300


def run(agent: felis.Agent, steps: int) -> list[dict[str, Any]]:
    """``steps`` steps of the small reaching task; the ``learn`` reports."""
    env = Reach(seed=3)
    state, reports = env.reset(), []
    for _ in range(steps):
        action = agent.act(state)
        assert np.all(np.isfinite(action))
        state, reward, done = env.step(action)
        agent.observe(reward, state, False, done)
        reports.append(dict(agent.learn()))
        if done:
            state = env.reset()
    return reports


@pytest.mark.parametrize("case", list(CASES))
def test_every_algorithm_learns_on_its_thread_and_saves(case: str, tmp_path: Path) -> None:
    algorithm, settings = CASES[case]
    agent = felis.Agent(algorithm, 1, 1, seed=1, **settings)
    assert not agent.asynchronous and agent.learning_progress is None
    agent.start_learning()
    assert agent.asynchronous
    reports = run(agent, STEPS)
    assert agent.catch_up(timeout=30.0)
    progress = agent.learning_progress
    assert progress is not None
    assert progress["received"] == STEPS and progress["done"] <= progress["due"]
    # BAC learns in observe: each transition taken in is its update and a new policy.
    assert progress["version"] > 0
    if algorithm != "bac":
        assert progress["done"] > 0
        reported = sum(r["replays"] for r in reports) + agent.learn()["replays"]
        assert 0 < reported <= progress["done"]
    # Saved while learning: the bytes of the inline agent it stops as, and they load.
    path = tmp_path / "agent.ckpt"
    agent.save(path)
    data = agent.to_bytes()
    assert path.read_bytes() == data
    assert pickle.loads(pickle.dumps(agent)).to_bytes() == data
    final = agent.stop_learning()
    assert final["done"] == progress["done"] and not agent.asynchronous
    assert agent.to_bytes() == data
    loaded = felis.Agent.load(path)
    assert loaded.steps == STEPS and loaded.to_bytes() == data
    # The loaded agent goes on in either mode.
    loaded.start_learning()
    run(loaded, 20)
    assert loaded.stop_learning()["received"] == 20


def test_reads_of_the_learner_wait_for_an_update_boundary() -> None:
    algorithm, settings = CASES["replaying-bac"]
    agent = felis.Agent(algorithm, 1, 1, seed=2, **settings)
    inline = felis.Agent.from_bytes(agent.to_bytes())
    agent.start_learning()
    run(agent, 50)
    states = np.linspace(-1.0, 1.0, 7).reshape(7, 1)
    assert agent.mean_actions(states).shape == (7, 1)
    assert agent.values(states).shape == (7,)
    assert agent.database_len == 50
    assert set(agent.policy_parameters()) == {"hidden", "output", "sigma"}
    assert set(agent.layer_norms()) == set(inline.layer_norms())
    assert isinstance(agent.replays_due, int)
    agent.stop_learning()
    assert agent.stop_learning()["received"] == 0  # inline already: zeros


def test_a_run_learns_asynchronously_in_the_real_time_clock(tmp_path) -> None:
    from felis.checkpoint import load_agent
    from felis.config import Config, ConfigError
    from felis.trials import load_trials

    settings: dict[str, float] = {
        "actor_hidden": 32,
        "critic_hidden": 32,
        "batch_size": 32,
        "learning_starts": 50,
    }
    config = Config(
        algorithm="sac",
        clock="real-time",
        learning="async",
        steps=150,  # 1.5 s of wall time: trials of 0.5 s at 10 ms
        settings=settings,
        env_options={"trial_duration": 0.5},
    )
    result = felis.train(config, run_dir=tmp_path / "run", tensorboard=False)
    assert not result.agent.asynchronous  # the thread is stopped with the run
    _, columns = load_trials(tmp_path / "run" / "trials.csv")
    assert columns["replays"].sum() > 0  # the learner thread's updates, booked per trial
    assert (columns["response_ms_p99"] > 0).all()
    agent, _ = load_agent(tmp_path / "run")
    assert agent.to_bytes() == result.agent.to_bytes()
    assert felis.resume(tmp_path / "run", steps=200).steps >= 200  # async again, to the end
    with pytest.raises(ConfigError, match="give clock = real-time"):
        config.replace(clock="simulated").validate()
