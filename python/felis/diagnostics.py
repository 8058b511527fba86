"""Diagnostics of a run, one row per trial in the run folder's ``diagnostics.csv``.

Two kinds, both read from the learner and never written to it:

- the replays' own counts, summed over each trial from ``Agent.learn()``'s statistics: the
  density-ratio products (ln of the last term's, how many replays b capped and at which term
  first), the age of the replayed tuples and the sums that stopped early at a trial's end or at
  the newest tuple;
- every ``every`` trials, the networks (:class:`NetworkProbe`): the norm of each layer's
  weights, the actor's output saturation over the trial's states, the drift of the policy's
  mean on a fixed probe set of states (the first trial's), and the critic's error against the
  trial's discounted return.

They are computed at a trial's end, outside the timed ``learn`` call.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["DIAGNOSTIC_COLUMNS", "NETWORK_COLUMNS", "REPLAY_COLUMNS", "NetworkProbe", "ReplaySums"]

#: Per-trial replay diagnostics (means over the trial's replays, shares of them).
REPLAY_COLUMNS = (
    "mean_ln_product",  # ln of the uncapped density-ratio product of the last term
    "capped_replay_share",  # replays with a capped term
    "mean_first_capped",  # term index k of their first capped term (0: the first term)
    "mean_age",  # steps from the replayed tuple i to the newest tuple
    "trial_end_share",  # sums that stopped before K + 1 terms at a trial's end
    "newest_share",  # ... at the newest tuple
)

#: Diagnostics of the networks, every ``every`` trials (empty cells in the other rows).
NETWORK_COLUMNS = (
    "actor_hidden_norm",
    "actor_output_norm",
    "critic_hidden_norm",
    "critic_output_norm",
    "saturation",  # share of |mu_j(s)| above the action scale over the trial's states
    "policy_drift",  # mean |mu(s) - mu_prev(s)| on the probe states since the last diagnosis
    "critic_error",  # mean V(s_t) - G_t over the trial's states
    "critic_abs_error",  # mean |V(s_t) - G_t|
)

#: diagnostics.csv's columns.
DIAGNOSTIC_COLUMNS = ("trial", "robot_time", *REPLAY_COLUMNS, *NETWORK_COLUMNS)

#: States of the first trial kept as the probe set of the policy's drift.
PROBE_STATES = 100


class ReplaySums:
    """A trial's sums behind :data:`REPLAY_COLUMNS`, from ``learn()`` statistics."""

    def __init__(self, values: Sequence[float] | None = None) -> None:
        # replays, then ln products, capped replays, first capped k, ages, trial-end and
        # newest stops: each summed over the replays
        self.sums = [float(v) for v in values] if values is not None else [0.0] * 7

    def add(self, stats: Mapping[str, Any]) -> None:
        """Adds a ``learn()`` call's statistics (an agent without them adds nothing)."""
        n = stats["replays"]
        if not n or "mean_age" not in stats:
            return
        capped = stats["capped_replay_share"] * n
        s = self.sums
        s[0] += n
        s[1] += stats["mean_ln_product"] * n
        s[2] += capped
        s[3] += stats["mean_first_capped"] * capped
        s[4] += stats["mean_age"] * n
        s[5] += stats["trial_end_share"] * n
        s[6] += stats["newest_share"] * n

    def means(self) -> dict[str, float]:
        """The trial's :data:`REPLAY_COLUMNS` (NaN where there is nothing to average)."""
        replays, ln_product, capped, first, age, ends, newest = self.sums

        def per(x: float, n: float) -> float:
            return x / n if n else math.nan

        return dict(
            zip(
                REPLAY_COLUMNS,
                (
                    per(ln_product, replays),
                    per(capped, replays),
                    per(first, capped),
                    per(age, replays),
                    per(ends, replays),
                    per(newest, replays),
                ),
                strict=True,
            )
        )


def discounted_returns(rewards: Sequence[float], gamma: float, tail: float) -> np.ndarray:
    """G_t = r_t + gamma G_{t+1} over a trial, G after its last step = ``tail``."""
    out, g = [], float(tail)
    for r in reversed(rewards):  # plain floats: a tenth of the time of NumPy's element access
        g = r + gamma * g
        out.append(g)
    return np.array(out[::-1])


class NetworkProbe:
    """The networks' diagnostics every ``every`` trials (0: never); its state goes into the
    runner's snapshot.

    Args:
        every: Trials between diagnoses.
        action_scale: The action magnitude beyond which the actor's output counts as
            saturated (the environment's action bound; NaN: not measured).
    """

    def __init__(self, every: int, action_scale: float) -> None:
        if not isinstance(every, int) or isinstance(every, bool) or every < 0:
            raise ValueError(f"diagnose_every must be a whole number >= 0, got {every!r}")
        self.every = every
        self.action_scale = action_scale
        self.probe: np.ndarray | None = None  # the probe states
        self.probe_mu: np.ndarray | None = None  # mu on them at the last diagnosis

    def records(self, trial: int) -> bool:
        """Whether the runner should keep the states of trial number ``trial``."""
        return self.every > 0 and (self.probe is None or trial % self.every == 0)

    def diagnose(
        self,
        agent: Any,
        trial: int,
        states: np.ndarray,
        rewards: Sequence[float],
        next_state: np.ndarray,
        terminal: bool,
    ) -> dict[str, float]:
        """The :data:`NETWORK_COLUMNS` of trial ``trial`` (its ``states`` as rows, ``rewards``,
        and how it ended), or nothing between diagnoses or for an agent without the reads."""
        if not hasattr(agent, "layer_norms"):
            return {}
        if self.probe is None:
            step = max(1, len(states) // PROBE_STATES)
            self.probe = np.ascontiguousarray(states[::step][:PROBE_STATES])
        if self.every == 0 or trial % self.every:
            return {}
        out = {f"{k}_norm": v for k, v in agent.layer_norms().items()}
        try:
            mu = agent.mean_actions(states)
            probe_mu = agent.mean_actions(self.probe)
        except RuntimeError:  # no arctan-perceptron actor
            pass
        else:
            if not math.isnan(self.action_scale):
                out["saturation"] = float(np.mean(np.abs(mu) > self.action_scale))
            if self.probe_mu is not None:
                out["policy_drift"] = float(np.mean(np.abs(probe_mu - self.probe_mu)))
            self.probe_mu = probe_mu
        gamma = agent.settings.get("gamma")
        try:
            values = agent.values(states)
            tail = 0.0 if terminal else float(agent.values(next_state[None, :])[0])
        except RuntimeError:  # no critic of the state alone
            return out
        # The trial's discounted return; a cut trial bootstraps from the critic's V(s_T).
        error = values - discounted_returns(rewards, gamma, tail)
        out["critic_error"] = float(np.mean(error))
        out["critic_abs_error"] = float(np.mean(np.abs(error)))
        return out

    def snapshot(self) -> dict[str, Any]:
        return {"probe": self.probe, "probe_mu": self.probe_mu}

    def restore(self, snapshot: dict[str, Any] | None) -> None:
        snapshot = snapshot or {}
        self.probe = snapshot.get("probe")
        self.probe_mu = snapshot.get("probe_mu")
