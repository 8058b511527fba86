"""The one rollout loop behind evaluation and pictures."""

from __future__ import annotations

import numpy as np

from felis.envs.rollout import rollout


class Counter:
    """State = steps taken; the trial ends (terminal) at `end`; reward = the action."""

    def __init__(self, end: int) -> None:
        self.end, self.t = end, 0
        self.seeds: list[int | None] = []

    def reset(self, *, seed=None):
        self.seeds.append(seed)
        self.t = 0
        return np.zeros(1), {"x_position": 0.0}

    def step(self, action):
        self.t += 1
        return np.full(1, float(self.t)), float(action), self.t == self.end, False, {}


def test_rollout_yields_the_reset_then_each_step_to_the_trial_end() -> None:
    env = Counter(end=3)
    steps = list(rollout(env, lambda s: 2.0 * s[0], seed=7))
    assert env.seeds == [7]
    assert [s.index for s in steps] == [0, 1, 2, 3]
    assert steps[0].info == {"x_position": 0.0} and steps[0].reward == 0.0
    # The policy saw each state: the reward of step i is twice the state it acted on, i - 1.
    assert [s.reward for s in steps[1:]] == [0.0, 2.0, 4.0]
    assert [s.terminal for s in steps] == [False, False, False, True]


def test_rollout_stops_after_max_steps() -> None:
    env = Counter(end=100)
    steps = list(rollout(env, lambda s: 0.0, max_steps=5))
    assert env.seeds == [None] and steps[-1].index == 5 and not steps[-1].terminal
    assert env.t == 5, "no step beyond the limit"
