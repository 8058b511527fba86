"""Faults and bad input at the agent's API: no call panics or aborts the process, learning
diverges by one rule for every learner, and loose types follow one rule each."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest

import felis

if TYPE_CHECKING:
    from felis._core import AlgorithmName

SMALL: dict[str, Any] = {"actor_hidden": 3, "critic_hidden": 3}
REPLAY: dict[str, Any] = {**SMALL, "database_size": 20}


def run_child(code: str, *, address_space_gib: float) -> subprocess.CompletedProcess[str]:
    """Runs `code` in a fresh Python under an address-space limit (so that a huge allocation
    fails at once instead of swapping); the child prints its findings as JSON on its last line."""
    limit = int(address_space_gib * 2**30)
    prelude = textwrap.dedent(
        f"""
        import resource
        resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
        """
    )
    return subprocess.run(
        [sys.executable, "-c", prelude + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "RUST_BACKTRACE": "0"},
    )


# Every numeric argument of the API, with the extremes of the types a caller could pass.
SWEEP = """
import json, math, tempfile
import numpy as np
import felis

EXTREMES = [
    0, 1, -1, 2**31 - 1, 2**31, 2**53 + 1, 2**63 - 1, 2**63, -(2**63), -(2**63) - 1,
    2**64 - 1, 2**64, -(2**64), 10**400, 0.5, -0.5, 1e12, 1e300, -1e300, 9.2e18,
    math.inf, -math.inf, math.nan, True, False, np.int64(2**63 - 1), np.uint64(2**64 - 1),
    np.float32(np.inf), np.float64(1e308), None, "1",
]
SMALL = {"actor_hidden": 3, "critic_hidden": 3}
unclean = []

def call(label, f):
    try:
        f()
    except Exception:
        pass  # a clean Python exception: what bad input must give
    except BaseException as e:  # pyo3's PanicException is a BaseException
        unclean.append(f"{label}: {type(e).__name__}: {e}")

def agent(algorithm="replaying-bac"):
    extra = {"database_size": 10} if algorithm != "bac" else {}
    a = felis.Agent(algorithm, 2, 1, seed=0, **SMALL, **extra)
    a.act([0.1, 0.2])
    a.observe(0.5, [0.2, 0.3], False, False)
    return a

for v in EXTREMES:
    for name in ("obs_dim", "act_dim"):
        sizes = {"obs_dim": 2, "act_dim": 1, name: v}
        call(f"{name}={v!r}", lambda: felis.Agent("bac", **sizes, **SMALL))
    call(f"seed={v!r}", lambda: felis.Agent("bac", 2, 1, seed=v, **SMALL))
    for algorithm in felis.algorithms():
        for s in felis.algorithm_schema()[felis.algorithms().index(algorithm)]["settings"]:
            key = "lambda_" if s == "lambda" else s
            call(f"{algorithm} {key}={v!r}", lambda: felis.Agent(algorithm, 2, 1, **{key: v}))
    for algorithm in ("bac", "replaying-bac"):
        a = agent(algorithm)
        call(f"{algorithm} learn(max_replays={v!r})", lambda: a.learn(v, time_budget=0.01))
        call(f"{algorithm} learn(time_budget={v!r})", lambda: a.learn(3, time_budget=v))
        # (a count too large to run is also a budget past the limit: refused, no hang)
        call(f"{algorithm} learn({v!r}, {v!r})", lambda: a.learn(v, time_budget=v))
        call(f"{algorithm} act([{v!r}, 0])", lambda: a.act([v, 0.0], explore=False))
        call(f"{algorithm} value([{v!r}, 0])", lambda: a.value([v, 0.0]))
        b = agent(algorithm)
        b.act([0.2, 0.3])
        call(f"{algorithm} observe(reward={v!r})", lambda: b.observe(v, [0.0, 0.0], False, False))
        call(f"{algorithm} observe([{v!r}, 0])", lambda: b.observe(0.0, [v, 0.0], False, False))
    for dtype in (np.int8, np.int64, np.uint64, np.float32, np.float64):
        try:
            x = np.array([v, 0], dtype=dtype)
        except Exception:
            continue
        call(f"act({dtype.__name__} [{v!r}, 0])", lambda: agent().act(x))
call("from_bytes(header)", lambda: felis.Agent.from_bytes(b"FELISAGT\\x02\\x00\\x00\\x00"))
with tempfile.TemporaryDirectory() as d:
    call("save(a folder)", lambda: agent().save(d))
    call("load(a folder)", lambda: felis.Agent.load(d))
print(json.dumps(unclean))
"""


def test_no_numeric_argument_of_the_api_can_panic() -> None:
    child = run_child(SWEEP, address_space_gib=4)
    assert child.returncode == 0, f"the sweep crashed ({child.returncode}): {child.stderr[-2000:]}"
    unclean = json.loads(child.stdout.strip().splitlines()[-1])
    assert unclean == [], "\n".join(unclean)
    assert "panicked" not in child.stderr, child.stderr[-2000:]


def test_time_budgets_and_counts_out_of_range_say_what_to_pass() -> None:
    agent = felis.Agent("replaying-bac", 2, 1, **REPLAY)
    for t in (9.2e18, 1e300, float("inf"), -1.0, float("nan")):
        with pytest.raises(ValueError, match="time_budget must be .* from 0 to .*None"):
            agent.learn(time_budget=t)
    assert agent.learn(max_replays=2**64 - 1, time_budget=0.0)["replays"] == 0
    with pytest.raises(OverflowError, match="max_replays must be at most 2\\*\\*64 - 1"):
        agent.learn(max_replays=2**64)
    with pytest.raises(ValueError, match="max_replays must be >= 0"):
        agent.learn(max_replays=-(2**70))
    assert felis.Agent("bac", 1, 1, seed=2**64 - 1, **SMALL).seed == 2**64 - 1
    with pytest.raises(OverflowError, match="seed must be at most"):
        felis.Agent("bac", 1, 1, seed=2**64, **SMALL)
    with pytest.raises(TypeError, match="obs_dim must be an int"):
        felis.Agent("bac", 2.0, 1)  # type: ignore[arg-type]


ALLOCATIONS = """
import json, felis
outcomes = []
for algorithm, obs_dim, settings in [
    ("bac", 3_000_000, {}),  # about 11 GB of parameters and traces
    ("replaying-bac", 31, {"database_size": 50_000_000}),  # about 28 GB of database
    ("replaying-bac", 31, {"database_size": 10**12}),  # refused by the size check
    ("sac", 31, {"database_size": 50_000_000}),  # about 14 GB of replay buffer
    ("sac", 31, {"actor_hidden": 65_536, "critic_hidden": 65_536}),  # refused: 192 GB
]:
    try:
        felis.Agent(algorithm, obs_dim=obs_dim, act_dim=6, **settings)
        outcomes.append(["made", ""])
    except (MemoryError, ValueError) as e:
        outcomes.append([type(e).__name__, str(e)])
felis.Agent("replaying-bac", 31, 6)  # the process goes on
print(json.dumps(outcomes))
"""


def test_an_allocation_the_system_refuses_is_a_memory_error_not_an_abort() -> None:
    child = run_child(ALLOCATIONS, address_space_gib=3)
    assert child.returncode == 0, f"the child died ({child.returncode}): {child.stderr[-2000:]}"
    (bac, database, huge, sac_buffer, sac_widths) = json.loads(
        child.stdout.strip().splitlines()[-1]
    )
    for kind, message in (bac, database, sac_buffer):
        assert kind == "MemoryError", message
        assert "out of memory" in message and "use smaller sizes" in message, message
    assert huge[0] == "ValueError" and "database_size" in huge[1], huge
    assert sac_widths[0] == "ValueError" and "hidden widths" in sac_widths[1], sac_widths


SAC: dict[str, Any] = {**SMALL, "database_size": 20, "batch_size": 4, "learning_starts": 2}
SETTINGS_OF: dict[AlgorithmName, dict[str, Any]] = {
    "bac": SMALL,
    "replaying-bac": REPLAY,
    "replaying-qac": REPLAY,
    "sac": SAC,
}


@pytest.mark.parametrize("algorithm", ["bac", "replaying-bac", "replaying-qac"])
def test_every_learner_diverges_on_huge_rewards_and_is_not_saved(
    algorithm: AlgorithmName, tmp_path: Path
) -> None:
    agent = felis.Agent(algorithm, 1, 1, seed=0, **SETTINGS_OF[algorithm])
    path = tmp_path / "agent.ckpt"
    state = [0.0]
    for _ in range(5):
        agent.act(state)
        agent.observe(1.0, state, False, False)
        agent.learn()
    agent.save(path)
    kept = path.read_bytes()
    # 1e308 is finite, but not the values the critic would have to learn from it.
    with pytest.raises(felis.DivergenceError, match="diverged"):
        for _ in range(20):
            agent.act(state)
            agent.observe(1e308, state, False, False)
            agent.learn()
    for refused in (
        lambda: agent.save(path),
        agent.to_bytes,
        lambda: pickle.dumps(agent),
        lambda: agent.act(state),
        lambda: agent.learn(),
    ):
        with pytest.raises(felis.DivergenceError, match="cannot go on or be saved"):
            refused()
    assert path.read_bytes() == kept, "the last good checkpoint is kept"
    assert os.listdir(tmp_path) == ["agent.ckpt"], "nothing else was written"


@pytest.mark.parametrize("batch_norm", [0, 1])
def test_sac_refuses_values_past_f32_and_a_step_it_cannot_take_leaves_it_usable(
    batch_norm: int, tmp_path: Path
) -> None:
    agent = felis.Agent("sac", 1, 1, seed=0, **SAC, batch_norm=batch_norm)
    state = [0.0]
    for _ in range(5):
        agent.act(state)
        agent.observe(1.0, state, False, False)
        agent.learn()
    kept = agent.to_bytes()
    # Past f32's range: refused before anything changes, a ValueError that names the range.
    for refused in (
        lambda: agent.act([1e39], explore=False),
        lambda: agent.act([3.4e38]),
    ):
        with pytest.raises(ValueError, match=r"beyond this learner's range of \+-1e\+?18.*f32"):
            refused()
    agent.act(state)
    with pytest.raises(ValueError, match="reward.*f32"):
        agent.observe(1e39, state, False, False)
    with pytest.raises(ValueError, match="next_state.*f32"):
        agent.observe(1.0, [-1e300], False, False)
    agent.observe(1.0, state, False, False)
    assert agent.to_bytes() != kept  # the transition, once given right, was stored
    # Values inside the range whose updates would overflow f32: the step is not taken, and the
    # agent still acts, learns on and saves.
    with pytest.raises(felis.DivergenceError, match="not taken"):
        for i in range(50):
            agent.act(state)
            agent.observe(1e18 * (-1) ** i, [1e18 * (-1) ** i], False, False)
            agent.learn()
    assert np.isfinite(agent.act(state, explore=False)).all()
    agent.save(tmp_path / "agent.ckpt")
    again = felis.Agent.load(tmp_path / "agent.ckpt")
    assert again.to_bytes() == agent.to_bytes()


def test_bools_are_not_numbers() -> None:
    for key in ("sigma", "actor_hidden", "gamma", "lambda_"):
        with pytest.raises(TypeError, match=f"{key.rstrip('_')} must be a number, got the bool"):
            felis.Agent("bac", 1, 1, **dict[str, Any]({key: True}))
    with pytest.raises(TypeError, match="bool"):
        felis.Agent("bac", 1, 1, sigma=np.bool_(True))  # type: ignore[arg-type]
    bool_args: list[dict[str, Any]] = [{"seed": True}, {"obs_dim": True}]
    for args in bool_args:
        with pytest.raises(TypeError, match="must be an int, got the bool"):
            felis.Agent("bac", **dict[str, Any]({"obs_dim": 1, "act_dim": 1, **args}))
    agent = felis.Agent("replaying-bac", 1, 1, **REPLAY)
    with pytest.raises(TypeError, match="max_replays must be an int, got the bool"):
        agent.learn(max_replays=True)
    with pytest.raises(TypeError, match="time_budget must be a number, got the bool"):
        agent.learn(time_budget=True)
    agent.act([0.0])
    with pytest.raises(TypeError, match="reward must be a number, got the bool"):
        agent.observe(True, [0.0], False, False)
    with pytest.raises(TypeError, match="bool"):
        agent.observe(0.0, [True], False, False)
    with pytest.raises(TypeError, match="dtype bool"):
        agent.observe(0.0, np.array([True]), False, False)
    agent.observe(np.float64(0.5), [0.0], False, False)
    assert agent.steps == 1


def test_a_transition_ends_its_trial_one_way() -> None:
    agent = felis.Agent("replaying-bac", 1, 1, **REPLAY)
    agent.act([0.0])
    with pytest.raises(ValueError, match="terminal and truncated are both true.*one way"):
        agent.observe(0.0, [0.1], True, True)
    agent.observe(0.0, [0.1], True, False)  # the transition in flight survived the refusal
    assert (agent.steps, agent.trials) == (1, 1)


def test_integer_states_are_taken_exactly_in_arrays_as_in_lists() -> None:
    agent = felis.Agent("bac", 3, 2, seed=3, **SMALL)
    want = agent.act(np.array([1.0, -2.0, 7.0]), explore=False)
    for state in (
        [1, -2, 7],
        np.array([1, -2, 7], dtype=np.int64),
        np.array([1, -2, 7], dtype=np.int32),
        np.array([1, -2, 7], dtype=np.int8),
        np.array([1, 0, -2, 0, 7], dtype=np.int64)[::2],  # a strided view
    ):
        np.testing.assert_array_equal(agent.act(state, explore=False), want)
    np.testing.assert_array_equal(
        agent.act(np.array([1, 254, 7], dtype=np.uint8), explore=False),
        agent.act([1.0, 254.0, 7.0], explore=False),
    )
    big = 2**53 + 1  # float64 would round it
    for state in ([big, 0, 0], np.array([big, 0, 0], dtype=np.int64)):
        with pytest.raises(ValueError, match="2\\*\\*53"):
            agent.act(state, explore=False)
    assert agent.value([2**53, 0, 0]) == agent.value([2.0**53, 0.0, 0.0])


def test_the_next_save_removes_a_killed_saves_temporary_file(tmp_path: Path) -> None:
    path = tmp_path / "agent.ckpt"
    # A save killed midway leaves its temporary file, named by its process; a process that still
    # runs may be writing its own.
    killed = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    dead = int(killed.stdout)
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        stale = [f".agent.ckpt.tmp{dead}", f"agent.ckpt.tmp{dead}"]  # now and of earlier felis
        kept = [f".agent.ckpt.tmp{live.pid}", f".other.ckpt.tmp{dead}"]
        for name in stale + kept:
            (tmp_path / name).write_bytes(b"partial")
        felis.Agent("bac", 1, 1, **SMALL).save(path)
        assert sorted(os.listdir(tmp_path)) == sorted(kept + ["agent.ckpt"])
        assert felis.Agent.load(path).steps == 0
    finally:
        live.kill()
        live.wait()


def test_ctrl_c_ends_a_long_learn_call_and_leaves_the_agent_whole() -> None:
    # Python's own Ctrl-C handler: a shell that starts the tests in the background leaves
    # SIGINT ignored, and the child would inherit that.
    code = (
        "import signal, numpy as np, felis\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "agent = felis.Agent('replaying-bac', 3, 1, seed=0, actor_hidden=500, critic_hidden=500)\n"
        "for _ in range(20):\n"
        "    agent.act(np.zeros(3))\n"
        "    agent.observe(0.0, np.zeros(3), False, False)\n"
        "print('learning', flush=True)\n"
        "try:\n"
        "    agent.learn(max_replays=10**12)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted', len(agent.to_bytes()) > 0, flush=True)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "learning"
        time.sleep(0.5)  # well inside the call: 10^12 replays take years
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert out.strip() == "interrupted True", err


def test_a_time_budget_past_the_clock_is_named_in_its_shortest_form() -> None:
    agent = felis.Agent("replaying-bac", 3, 1, seed=0)
    with pytest.raises(ValueError, match=r"got 1e300; pass None") as refused:
        agent.learn(time_budget=1e300)
    assert len(str(refused.value)) < 200, refused.value
