"""A task small enough to learn in a test: move a point on a line to the origin."""

from __future__ import annotations

from typing import Any

import numpy as np

TRIAL_STEPS = 30


class Reach:
    """state = [position]; the action moves it by 0.1 clip(a, -1, 1); reward -|position|."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.position = 0.0
        self.t = 0

    def reset(self) -> np.ndarray:
        self.position = float(self.rng.uniform(-1.0, 1.0))
        self.t = 0
        return np.array([self.position])

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        move = 0.1 * float(np.clip(action[0], -1.0, 1.0))
        self.position = float(np.clip(self.position + move, -2.0, 2.0))
        self.t += 1
        return np.array([self.position]), -abs(self.position), self.t >= TRIAL_STEPS


def train(agent, steps: int, seed: int = 0) -> None:
    """Runs the act / observe / learn loop for `steps` steps."""
    env = Reach(seed)
    state = env.reset()
    for _ in range(steps):
        action = agent.act(state)
        next_state, reward, done = env.step(action)
        agent.observe(reward, next_state, False, done)
        agent.learn()
        state = env.reset() if done else next_state


def evaluate(agent, trials: int = 50) -> float:
    """Mean reward per step of the mean action."""
    env = Reach(1234)
    total = 0.0
    for _ in range(trials):
        state, done = env.reset(), False
        while not done:
            state, reward, done = env.step(agent.act(state, explore=False))
            total += reward
    return total / (trials * TRIAL_STEPS)


# Settings that learn the task within a second (the paper's are for the Half-Cheetah).
_ACTOR_CRITIC = dict(
    sigma=0.5, actor_hidden=10, critic_hidden=20, beta_theta=1e-3, beta_v=1e-2, gamma=0.9
)
_REPLAY = dict(rho=0.5, c0=10, c1=1.0, database_size=2000)
SMALL: dict[str, dict[str, Any]] = {
    "bac": dict(_ACTOR_CRITIC, lambda_=0.5),
    "replaying-bac": dict(_ACTOR_CRITIC, alpha=0.9, **_REPLAY),
    "replaying-qac": dict(_ACTOR_CRITIC, alpha=0.9, **_REPLAY),
    "olpomdp": dict(sigma=0.5, actor_hidden=10, beta_theta=1e-4, alpha=0.95, **_REPLAY),
}
STEPS = {"bac": 20_000, "replaying-bac": 3_000, "replaying-qac": 6_000, "olpomdp": 6_000}
