"""The runner: both clocks, the trial accounts, snapshots, and non-Gymnasium environments."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from reach import SMALL, Reach

import felis
from felis.clocks import RealTimeClock, SimulatedClock
from felis.envs import FunctionEnv, control_period
from felis.runner import Runner, run
from felis.trials import Trial, write_trials_csv


def test_run_counts_robot_time_and_trials() -> None:
    env = felis.envs.make("felis/HalfCheetah-v0")
    agent = felis.Agent("replaying-bac", 31, 6, seed=0)
    seen: list[Trial] = []
    trials = run(env, agent, robot_seconds=12.0, seed=0, on_trial_end=seen.append)
    assert control_period(env) == 0.01
    assert agent.steps == 1200
    assert seen == trials and len(trials) >= 2, "5-second trials, or shorter on a fall"
    assert all(t.steps <= 500 for t in trials)
    assert [t.trial for t in trials] == list(range(1, len(trials) + 1))
    assert trials[-1].replays == 30 * trials[-1].steps, "nu(t) = c0 once t >= c0 / c1"
    assert np.isfinite([t.mean_reward for t in trials]).all()
    assert all(abs(t.mean_speed) < 5 for t in trials)
    ends = np.cumsum([t.steps for t in trials]) * 0.01
    np.testing.assert_allclose([t.robot_time for t in trials], ends)
    # The reward terms are reported per trial and add up to the reward.
    first = trials[0]
    assert set(first.terms) == {k for k in first.terms if k.startswith("reward_")}
    assert len(first.terms) == 9
    assert sum(first.terms.values()) == pytest.approx(first.mean_reward, abs=1e-9)
    assert first.terms["reward_speed"] == first.mean_speed
    assert 8.0 < first.mean_k < 10.0 and 0.0 <= first.capped_share <= 1.0


def test_pendulum_runs_through_the_adapter() -> None:
    env = felis.envs.make("Pendulum-v1")
    agent = felis.Agent("bac", 3, 1, seed=0)
    trials = run(env, agent, robot_seconds=2 * 200 * control_period(env), seed=0)
    assert len(trials) == 2 and trials[0].steps == 200
    assert trials[0].terms == {} and np.isnan(trials[0].mean_speed)
    assert trials[0].replays == 0, "BAC learns in observe()"


def test_trials_csv_round_trip(tmp_path: Path) -> None:
    trials = [Trial(1, 5.0, 500, -0.1, 0.2, 15000, 9.0, 0.01, 0.5, 1.5, terms={"reward_x": 0.3})]
    path = tmp_path / "trials.csv"
    write_trials_csv(path, trials)
    with path.open() as f:
        rows = list(csv.DictReader(f))
    assert rows[0]["trial"] == "1" and float(rows[0]["mean_speed"]) == 0.2
    assert float(rows[0]["reward_x"]) == 0.3 and rows[0]["deadline_misses"] == "0"
    assert [p.name for p in tmp_path.iterdir()] == ["trials.csv"]


# --------------------------------------------------------------------------------------------
# Snapshots: a runner restored from one continues exactly
# --------------------------------------------------------------------------------------------
def test_snapshot_and_restore_continue_exactly() -> None:
    def fresh() -> Runner:
        env = felis.envs.make("felis/HalfCheetah-v0")
        agent = felis.Agent("replaying-bac", 31, 6, seed=3, c0=4, database_size=1000)
        return Runner(env, agent, seed=3)

    whole = fresh()
    trials_whole: list[Trial] = []
    whole.on_trial_end = trials_whole.append
    whole.run(1300)

    part = fresh()
    trials_part: list[Trial] = []
    part.on_trial_end = trials_part.append
    part.run(777)  # mid-trial
    snapshot, env_state = part.snapshot(), part.env.unwrapped.get_state()
    agent_bytes = part.agent.to_bytes()

    again = fresh()
    again.on_trial_end = trials_part.append
    again.agent = felis.Agent.from_bytes(agent_bytes)
    again.env.reset(seed=0)
    again.env.unwrapped.set_state(env_state)
    again.restore(snapshot)
    again.run(1300 - 777)
    assert again.agent.to_bytes() == whole.agent.to_bytes()
    strip = [{**t.row(), "wall_time": 0} for t in trials_whole]
    assert strip == [{**t.row(), "wall_time": 0} for t in trials_part]


# --------------------------------------------------------------------------------------------
# The real-time clock, on a fake clock: no test depends on the machine's speed
# --------------------------------------------------------------------------------------------
class FakeClock:
    """Time in abstract units that moves only when the code under test spends it."""

    def __init__(self) -> None:
        self.t = 0.0
        self.sleeps: list[float] = []

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0, "never asked to sleep a negative time"
        self.sleeps.append(seconds)
        self.t += seconds


class FakeEnv:
    """Each step costs `costs[i]` time units; trials of 5 steps; period 10 units."""

    control_period = 10.0

    def __init__(self, clock: FakeClock, costs: list[float]) -> None:
        self.clock, self.costs, self.i, self.t = clock, costs, 0, 0

    def reset(self, *, seed=None):
        self.t = 0
        return np.zeros(2), {}

    def step(self, action):
        self.clock.t += self.costs[self.i % len(self.costs)]
        self.i += 1
        self.t += 1
        return np.full(2, float(self.i)), 1.0, False, self.t == 5, {"reward_a": 1.0}


class FakeAgent:
    """Replays cost 1 unit each and stop at the budget, checked before each replay (as the
    Rust core does)."""

    algorithm = "replaying-bac"

    def __init__(self, clock: FakeClock, due: int) -> None:
        self.clock, self.replays_due = clock, due
        self.calls: list[tuple[int | None, float | None, int]] = []

    def act(self, state):
        return np.zeros(1)

    def observe(self, reward, next_state, terminal, truncated):
        pass

    def learn(self, max_replays=None, time_budget=None):
        deadline = self.clock.t + (time_budget if time_budget is not None else float("inf"))
        n = 0
        for _ in range(max_replays):
            if self.clock.t >= deadline:
                break
            self.clock.t += 1.0
            n += 1
        self.calls.append((max_replays, time_budget, n))
        return {"replays": n, "mean_k": 9.0, "mean_terms": 10.0, "capped_share": 0.0,
                "mean_abs_d": 1.0}  # fmt: skip


def real_time_runner(costs: list[float], due: int) -> tuple[Runner, FakeClock, FakeAgent]:
    clock = FakeClock()
    agent = FakeAgent(clock, due)
    rt = RealTimeClock(now=clock.now, sleep=clock.sleep, margin=0.0)
    return Runner(FakeEnv(clock, costs), agent, clock=rt), clock, agent


def test_real_time_paces_steps_and_caps_replays_at_nu() -> None:
    runner, clock, agent = real_time_runner([2.0], due=3)
    stats = runner.run(10)
    # Each period: 2 units of step, nu(t) = 3 replays, then a sleep to the deadline.
    assert [n for _, _, n in agent.calls] == [3] * 10
    assert clock.sleeps == [5.0] * 10
    assert clock.t == 100.0 and stats.wall_time == 100.0
    assert stats.deadline_misses == 0 and stats.replays == 30
    assert stats.real_time_factor == 1.0 and stats.replays_per_step == 3.0
    assert runner.trials == 2 and runner.steps == 10


def test_real_time_replays_until_the_deadline() -> None:
    runner, clock, agent = real_time_runner([2.0], due=50)
    stats = runner.run(6)
    # The first period learns 8 units (10 - 2); later ones stop one measured replay early.
    assert [n for _, _, n in agent.calls] == [8, 7, 7, 7, 7, 7]
    assert [budget for _, budget, _ in agent.calls] == [8.0, 7.0, 7.0, 7.0, 7.0, 7.0]
    assert stats.deadline_misses == 0
    assert clock.sleeps == [0.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    assert stats.replays == 43
    assert runner.snapshot()["replay_cost"] == 1.0, "the learn call's time per replay"


def test_one_slow_replay_does_not_stop_real_time_learning_for_good() -> None:
    runner, clock, agent = real_time_runner([2.0], due=3)
    fast_learn = agent.learn

    def first_replay_slow(max_replays=None, time_budget=None):
        if not agent.calls:  # one replay of 25 units, past a 10-unit period
            clock.t += 25.0
            agent.calls.append((max_replays, time_budget, 1))
            return {"replays": 1, "mean_k": 9.0, "mean_terms": 10.0, "capped_share": 0.0,
                    "mean_abs_d": 1.0}  # fmt: skip
        return fast_learn(max_replays, time_budget)

    agent.learn = first_replay_slow  # type: ignore[method-assign]
    stats = runner.run(30)
    # The estimate of 25 fades (x 0.9 per period without room) until a replay fits again, and
    # then the replays' own cost of 1 is measured.
    assert len(agent.calls) > 10 and agent.calls[-1][2] == 3
    assert runner.snapshot()["replay_cost"] == 1.0
    assert stats.deadline_misses == 1  # the slow replay's period alone


def test_run_to_trial_end_finishes_the_trial_in_progress() -> None:
    runner, _, _ = real_time_runner([2.0], due=3)  # trials of 5 steps
    stats = runner.run(7, to_trial_end=True)
    assert (stats.steps, runner.steps, runner.trials) == (10, 10, 2)
    stats = runner.run(5, to_trial_end=True)  # ends on a trial end: no step more
    assert (stats.steps, runner.trials) == (5, 3)

    steps_in_trial = [0]

    def step(action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        steps_in_trial[0] += 1
        return np.zeros(1), 0.0, False, steps_in_trial[0] % 4 == 0

    env = FunctionEnv(reset=lambda: np.zeros(1), step=step, control_period=0.01)
    agent = felis.Agent("replaying-bac", 1, 1, seed=0, **SMALL["replaying-bac"])
    simulated = Runner(env, agent)
    stats = simulated.run(6, to_trial_end=True)
    assert (stats.steps, simulated.trials) == (8, 2)


def test_real_time_counts_a_step_that_overran_its_period() -> None:
    runner, clock, agent = real_time_runner([2.0, 2.0, 13.0, 2.0, 2.0], due=3)
    trials: list[Trial] = []
    runner.on_trial_end = trials.append
    stats = runner.run(5)
    assert stats.deadline_misses == 1
    assert len(agent.calls) == 4, "no learning in the period that overran"
    assert trials[0].deadline_misses == 1 and trials[0].replays == 12
    # The overrun period started at 20 and ended at 33; the next period starts then (no burst).
    assert clock.t == 33.0 + 2 * 10.0
    assert stats.real_time_factor == pytest.approx(50.0 / 53.0)


def test_real_time_with_a_real_agent_does_nu_replays() -> None:
    # Fake periods of 10 "seconds" leave the real agent time for all of nu(t).
    clock = FakeClock()
    env = FunctionEnv(
        reset=lambda: np.zeros(1),
        step=lambda a: (np.zeros(1), 0.0, False, False),
        control_period=10.0,
    )
    agent = felis.Agent("replaying-bac", 1, 1, seed=0, **SMALL["replaying-bac"])
    rt = RealTimeClock(now=clock.now, sleep=clock.sleep)
    runner = Runner(env, agent, clock=rt)
    runner.run(20)  # nu(t) = min(10, t) saturates at t = 10
    stats = runner.run(10)
    assert stats.replays == 10 * agent.replays_due and stats.deadline_misses == 0


class FakeRobot:
    """A machine with its own clock: receive() waits for the next tick (period 10)."""

    control_period = 10.0

    def __init__(self, clock: FakeClock) -> None:
        self.clock, self.tick = clock, 10.0
        self.sent: list[tuple[float, float]] = []

    def reset(self, *, seed=None):
        return np.zeros(1), {}

    def send(self, action) -> None:
        self.sent.append((self.clock.t, float(action[0])))
        self.clock.t += 0.5

    def receive(self):
        self.clock.t = max(self.clock.t, self.tick)  # wait for the tick
        self.tick += 10.0
        return np.zeros(1), -1.0, False, False, {}


def test_a_robot_paces_the_loop_and_learns_while_it_moves() -> None:
    clock = FakeClock()
    robot = FakeRobot(clock)
    agent = FakeAgent(clock, due=100)
    rt = RealTimeClock(now=clock.now, sleep=clock.sleep, margin=0.0)
    runner = Runner(robot, agent, clock=rt)
    stats = runner.run(4)
    # The first period overran (no replay cost measured yet): its action went out late.
    assert [t for t, _ in robot.sent] == [0.0, 10.5, 20.0, 30.0]
    assert clock.sleeps == [], "the robot's receive() waits, not the runner"
    assert [n for _, _, n in agent.calls] == [10, 8, 9, 9]
    assert stats.deadline_misses == 1 and stats.steps == 4


def test_simulated_clock_asks_the_agent_how_many_replays_are_due() -> None:
    # No algorithm name is consulted: an agent with nothing due (as BAC, which learns in
    # observe()) is not asked to learn, one with nu(t) due is asked for exactly that.
    for due, calls in ((0, []), (3, [(3, None, 3)] * 4)):
        clock = FakeClock()
        agent = FakeAgent(clock, due)
        agent.algorithm = "bac"
        runner = Runner(FakeEnv(clock, [2.0]), agent, clock=SimulatedClock(now=clock.now))
        stats = runner.run(4)
        assert agent.calls == calls
        assert stats.replays == 3 * len(calls)
        assert stats.wall_time == 4 * 2.0 + stats.replays, "steps and replays, as they took"
        assert clock.sleeps == [], "the simulated clock never waits"


def test_function_env_runs_a_users_step_function() -> None:
    # The loop of docs/guide/your-robot.md: two plain functions.
    task = Reach(seed=0)

    def reset():
        return task.reset()

    def step(action):
        state, reward, done = task.step(action)
        return state, reward, False, done

    env = FunctionEnv(reset, step, control_period=0.01)
    agent = felis.Agent("replaying-bac", 1, 1, seed=0, **SMALL["replaying-bac"])
    trials = run(env, agent, robot_seconds=3.0)
    assert len(trials) == 10 and all(t.steps == 30 for t in trials)
    assert agent.steps == 300


def test_bad_clock_and_period() -> None:
    env = FunctionEnv(lambda: np.zeros(1), lambda a: (np.zeros(1), 0.0, False, False), 0.1)
    with pytest.raises(ValueError, match="clock"):
        Runner(env, felis.Agent("bac", 1, 1), clock="wall")
    with pytest.raises(ValueError, match="control_period"):
        FunctionEnv(lambda: 0, lambda a: (0, 0, 0, 0), control_period=0.0)


def test_real_time_counts_the_replays_due_beside_those_done() -> None:
    runner, clock, agent = real_time_runner([2.0, 2.0, 13.0, 2.0, 2.0], due=50)
    trials: list[Trial] = []
    runner.on_trial_end = trials.append
    stats = runner.run(3)
    # A resumed runner carries on the count of the trial in progress.
    resumed, _, _ = real_time_runner([2.0, 13.0, 2.0, 2.0, 2.0], due=50)
    resumed.restore(runner.snapshot())
    resumed.env.t = 3  # the environment's own state, restored beside the runner's
    resumed.on_trial_end = trials.append
    later = resumed.run(2)
    assert (stats.replays_due, later.replays_due) == (150, 100), "nu(t) = 50 each period"
    assert stats.replays_due_per_step == 50.0
    assert stats.replays + later.replays == trials[0].replays == 8 + 7 + 0 + 7 + 0
    assert trials[0].replays_due == 250 and trials[0].deadline_misses == 2
    assert "replays_due" not in trials[0].row(), "a figure for reports, not a CSV column"


class _NewestTickRobot(FakeRobot):
    """A robot that sends only its newest state: receive() waits for the next tick to come,
    the ticks missed while the agent worked are gone (as a remote robot's that do not wait)."""

    ticks = 0

    def receive(self):
        self.clock.t = 10.0 * (self.clock.t // 10.0 + 1)
        self.ticks += 1
        return np.zeros(1), -1.0, False, self.ticks % 10 == 0, {}  # trials of 10 ticks


class _SlowFirstUpdate(FakeAgent):
    """Its first update takes 25 units (a first SAC update's allocations), then 1 each."""

    def learn(self, max_replays=None, time_budget=None):
        if not self.calls:
            self.clock.t += 25.0
            self.calls.append((max_replays, time_budget, 1))
            return {"replays": 1, "mean_k": 9.0, "mean_terms": 10.0, "capped_share": 0.0,
                    "mean_abs_d": 1.0}  # fmt: skip
        return super().learn(max_replays, time_budget)


def test_one_long_update_does_not_leave_the_deadlines_behind_the_robots_ticks() -> None:
    clock = FakeClock()
    agent = _SlowFirstUpdate(clock, due=100)
    rt = RealTimeClock(now=clock.now, sleep=clock.sleep, margin=0.0)
    runner = Runner(_NewestTickRobot(clock), agent, clock=rt)
    trials: list[Trial] = []
    runner.on_trial_end = trials.append
    runner.run(60)
    # the long update misses its period; from the tick after it the deadlines follow the
    # robot's ticks again, and the agent learns once its measure of a replay's cost has faded
    assert [t.deadline_misses for t in trials] == [1, 0, 0, 0, 0, 0]
    assert sum(n for _, _, n in agent.calls[-10:]) > 0
