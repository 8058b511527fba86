"""felis export's ONNX policies: onnxruntime gives the action felis sends the environment, for
every learner and preset, within float32's error; and bad input is refused.

The tolerance is a forward error bound of the float32 computation, state by state and action by
action (Higham, "Accuracy and Stability of Numerical Algorithms", ch. 3): a dot product of n
terms and a bias, with the weights rounded to float32, is off by at most (n + 2) u times the sum
of the terms' magnitudes (u = 2^-24); the errors of a layer's input pass through the weights'
magnitudes; ReLU, arctan and tanh are 1-Lipschitz and add their own rounding. felis computes the
arctan perceptrons in float64 (against which float32's error is the whole difference) and sac in
float32 (two such errors). The test prints each case's largest difference (pytest -s).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces

import felis
from felis import cli, envs, presets
from felis.config import preset_config
from felis.errors import FelisError
from felis.onnx_policy import policy_model

ort = pytest.importorskip("onnxruntime", reason="the ONNX tests need the test extra")
pytest.importorskip("onnx", reason="the ONNX tests need the onnx extra")

U = 2.0**-24  # float32's unit roundoff
# onnxruntime's float32 atan and tanh were at most 4.4 u and 5.5 u from the exact value, relative,
# on an AMD EPYC (Rust's tanh is within 1 u): 16 u leaves room for other CPUs, and
# test_the_runtimes_activations_round_within_the_allowance checks it on the CPU at hand.
ACTIVATION_ROUNDING = 16 * U

LEARNERS = [(name, None) for name in ("bac", "replaying-bac", "olpomdp", "replaying-qac", "sac")]
CASES = LEARNERS + [(preset_config(name).algorithm, name) for name in presets.names()]
CASE_IDS = [preset or algorithm for algorithm, preset in CASES]
# sac at sizes that learn in a second, its actor updated often enough to move its statistics
SAC_SMALL = {
    "actor_hidden": 32,
    "critic_hidden": 32,
    "batch_size": 32,
    "learning_starts": 100,
    "database_size": 2000,
}
# Pendulum behind the action adapter at a scale of 0.2 (its torque of 2 at a = 0.2): the
# perceptrons' means after 300 steps and sac's at an action bound of 0.6 reach past the bounds.
Env = tuple[str, dict[str, Any], dict[str, float]]  # id, options, sac's settings for it
PENDULUM: Env = ("Pendulum-v1", {"action_scale": 0.2}, {"action_bound": 0.6})
HALF_CHEETAH: Env = (envs.HALF_CHEETAH_ID, {}, {})


def train(run_dir: Path, algorithm: str, preset: str | None, env: Env) -> felis.Agent:
    """300 steps of `algorithm` (with `preset`'s settings) on `env`; the run's agent."""
    env_id, options, sac_settings = env
    settings = dict(preset_config(preset).settings) if preset else {}
    if algorithm == "sac":
        settings.update(SAC_SMALL, **sac_settings)
    felis.train(
        algorithm=algorithm,
        env=env_id,
        env_options=options,
        steps=300,
        settings=settings,
        run_dir=run_dir,
        progress="none",
    )
    agent, _ = felis.load_agent(run_dir)
    return agent


def onnx_actions(path: Path, states: np.ndarray) -> np.ndarray:
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(["action"], {"state": states.astype(np.float32)})[0]


def mean_and_error(agent: felis.Agent, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean action of each state in float64 from the agent's parameters, and the bound on
    how far a float32 computation of it may be from it (the module's docstring)."""
    x = states.astype(np.float64)
    err = U * np.abs(x)  # the state rounded to float32
    if agent.algorithm == "sac":
        actor = agent.sac_actor()
        eps = actor["norm_eps"]
        stack: list[tuple[Any, np.ndarray, np.ndarray]] = [
            (lay["input_norm"], lay["weight"], lay["bias"]) for lay in actor["layers"]
        ]
        activations = ["relu"] * (len(stack) - 1) + ["tanh"]
    else:
        p = agent.policy_parameters()
        hidden, output = p["hidden"], p["output"]
        stack = [(None, hidden[:-1], hidden[-1]), (None, output[:, :-1].T, output[:, -1])]
        activations, eps = ["atan", "none"], 0.0
    for (norm, weight, bias), activation in zip(stack, activations, strict=True):
        w, b = np.abs(weight.astype(np.float64)), bias.astype(np.float64)
        if norm is not None:  # gain ((x - mean) / sqrt(var + eps)) + bias: 6 roundings
            scale = norm["gain"] / np.sqrt(norm["var"].astype(np.float64) + eps)
            magnitude = np.abs(scale) * (np.abs(x) + np.abs(norm["mean"])) + np.abs(norm["bias"])
            err = np.abs(scale) * err + 6 * U * magnitude
            x = scale * (x - norm["mean"]) + norm["bias"]
        n = weight.shape[0]
        err = err @ w + (n + 2) * U * (np.abs(x) @ w + np.abs(b))
        x = x @ weight.astype(np.float64) + b
        if activation == "relu":
            x = np.maximum(x, 0.0)
        elif activation in ("atan", "tanh"):
            x = np.arctan(x) if activation == "atan" else np.tanh(x)
            err = err + ACTIVATION_ROUNDING * np.abs(x)
    if agent.algorithm == "sac":
        bound = agent.sac_actor()["action_bound"]
        x, err = bound * x, bound * err + U * bound * np.abs(x)
    return x, err


def outside(agent: felis.Agent, diff: np.ndarray, err: np.ndarray) -> list[tuple[float, float]]:
    """The differences, and their bounds, that float32 arithmetic does not explain: beyond the
    bound of the ONNX model's computation and, for sac, felis's own (as large; the arctan
    perceptrons are float64 in felis, their error is next to float32's nothing)."""
    tolerance = 2 * err if agent.algorithm == "sac" else err
    beyond = diff > tolerance
    return list(zip(diff[beyond].tolist(), tolerance[beyond].tolist(), strict=True))


def environment_actions(env_id: str, options: dict, actions: np.ndarray) -> np.ndarray:
    """What the environment receives for the agent's `actions`: felis's own action adapter
    (ScaleAction), or felis/HalfCheetah-v0's clip to its action space (the paper's units)."""
    env: Any = envs.make(env_id, **options)
    try:
        if isinstance(env, envs.ScaleAction):
            return np.array([env.action(a) for a in actions], dtype=np.float64)
        return np.clip(actions, env.action_space.low, env.action_space.high)
    finally:
        env.close()


def adapter_error(env_id: str, options: dict, err: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The bound `err` of the agent's actions passed through the adapter: a product and a sum
    (and the reference's own rounding to the Box's float32); a clip adds none."""
    env: Any = envs.make(env_id, **options)
    try:
        if not isinstance(env, envs.ScaleAction):
            return err
        box = env.env.action_space
        assert isinstance(box, spaces.Box)
        per_unit = (box.high - box.low) / 2 / env.scale
        center = (box.high + box.low) / 2
        return np.abs(per_unit) * err + 5 * U * (np.abs(per_unit * actions) + np.abs(center))
    finally:
        env.close()


@pytest.mark.parametrize("env", [PENDULUM, HALF_CHEETAH], ids=["Pendulum", "HalfCheetah"])
@pytest.mark.parametrize(("algorithm", "preset"), CASES, ids=CASE_IDS)
def test_the_onnx_policy_is_the_action_felis_sends(tmp_path, algorithm, preset, env) -> None:
    env_id, options, _ = env
    agent = train(tmp_path / "run", algorithm, preset, env)
    if preset is not None and preset_config(preset).settings.get("batch_norm"):
        # crossq: evaluation normalises by running statistics that training moved
        for layer in agent.sac_actor()["layers"]:
            norm = layer["input_norm"]
            assert norm is not None and np.abs(norm["mean"]).max() > 0.01
            assert np.abs(norm["var"] - 1).max() > 0.05
    path = felis.export_policy(tmp_path / "run", tmp_path / "policy.onnx")
    states = np.random.default_rng(0).normal(0.0, 3.0, size=(1000, agent.obs_dim))
    mean = np.array([agent.act(s, explore=False) for s in states])
    expected = environment_actions(env_id, options, mean)
    got = onnx_actions(path, states)
    assert got.shape == expected.shape == (1000, agent.act_dim) and got.dtype == np.float32

    reference, err = mean_and_error(agent, states)
    np.testing.assert_allclose(reference, mean, rtol=1e-4, atol=1e-4 * np.abs(mean).max())
    tolerance = adapter_error(env_id, options, err, mean)
    diff = np.abs(got - expected)
    print(f"\n{preset or algorithm} on {env_id}: largest |onnx - felis| {diff.max():.3g}")
    assert not outside(agent, diff, tolerance)
    span = environment_actions(env_id, options, np.full((1, agent.act_dim), 1e9))
    assert tolerance.max() < 0.01 * span.max(), "a graph off by 1% of the range fails"
    if env_id == "Pendulum-v1":  # the clip: states whose actions reach past the bounds, and not
        clipped = np.abs(expected) >= 2.0
        assert 0.005 < clipped.mean() < 0.995, clipped.mean()
        np.testing.assert_array_equal(got[clipped], expected[clipped].astype(np.float32))


@pytest.mark.parametrize("algorithm", ["replaying-bac", "sac"])
def test_the_adapter_beneath_the_command_history_is_in_the_model(tmp_path, algorithm) -> None:
    # command_history = 2 puts the last two commands in the state (3 + 2 numbers); its wrapper
    # lies over the action adapter, which the model applies all the same.
    adapted = {"action_scale": 0.2}
    agent = train(
        tmp_path / "run", algorithm, None, ("Pendulum-v1", {**adapted, "command_history": 2}, {})
    )
    assert agent.obs_dim == 5
    path = felis.export_policy(tmp_path / "run", tmp_path / "policy.onnx")
    states = np.random.default_rng(4).normal(0.0, 3.0, size=(200, 5))
    mean = np.array([agent.act(s, explore=False) for s in states])
    expected = environment_actions("Pendulum-v1", adapted, mean)
    np.testing.assert_allclose(onnx_actions(path, states), expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(("op", "exact"), [("Atan", np.arctan), ("Tanh", np.tanh)])
def test_the_runtimes_activations_round_within_the_allowance(op: str, exact: Any) -> None:
    import onnx
    from onnx import helper

    x = helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, ["N"])
    y = helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, ["N"])
    graph = helper.make_graph([helper.make_node(op, ["x"], ["y"])], op, [x], [y])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(5)
    points = np.concatenate([np.linspace(-20, 20, 400_001), rng.normal(0, 3, 200_000)])
    points = points.astype(np.float32)
    want = exact(points.astype(np.float64))
    error = np.abs(session.run(["y"], {"x": points})[0] - want)
    assert np.all(error <= ACTIVATION_ROUNDING * np.abs(want)), error.max()
    assert error.max() > 0, "float32 rounds somewhere: the comparison is of the runtime's values"


def test_the_cli_writes_onnx_by_format_or_suffix(tmp_path: Path) -> None:
    run = tmp_path / "run"
    agent = train(run, "sac", "crossq", PENDULUM)
    assert cli.main(["export", str(run), "--format", "onnx"]) == 0
    assert cli.main(["export", str(run), "-o", str(tmp_path / "named.onnx")]) == 0
    assert (
        cli.main(["export", str(run), "-o", str(tmp_path / "both.onnx"), "--format", "onnx"]) == 0
    )
    states = np.random.default_rng(1).normal(size=(7, 3))
    by_format = onnx_actions(run / "policy.onnx", states)
    np.testing.assert_array_equal(onnx_actions(tmp_path / "named.onnx", states), by_format)
    expected = environment_actions(*PENDULUM[:2], np.array([agent.act(s, False) for s in states]))
    np.testing.assert_allclose(by_format, expected, atol=1e-5)


def test_the_model_says_what_it_is(tmp_path: Path) -> None:
    import onnx

    agent = felis.Agent("replaying-bac", 31, 6, seed=0)
    path = felis.export_policy(agent, tmp_path / "policy.onnx", env=envs.HALF_CHEETAH_ID)
    model = onnx.load(str(path))
    props = {p.key: p.value for p in model.metadata_props}
    assert props == {
        "felis": felis.__version__,
        "algorithm": "replaying-bac",
        "env": envs.HALF_CHEETAH_ID,
        "obs_dim": "31",
        "act_dim": "6",
    }
    (state,), (action,) = model.graph.input, model.graph.output
    dims = [
        [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim] for v in (state, action)
    ]
    assert (state.name, action.name, dims) == ("state", "action", [["N", 31], ["N", 6]])
    # felis/HalfCheetah-v0's bounds (its action_limit, 60 in the paper's units) are the clip's
    consts = {c.name: onnx.numpy_helper.to_array(c) for c in model.graph.initializer}
    np.testing.assert_array_equal(consts["adapter.high"], np.full(6, 60.0, np.float32))


def test_the_bound_catches_a_slip_of_batch_renormalisations_epsilon(tmp_path: Path) -> None:
    # The same model with the variance floor of PyTorch's BatchNorm (1e-5), not felis's 1e-3:
    # outside float32's error, where the exported one is inside it.
    agent = train(tmp_path / "run", "sac", "crossq", PENDULUM)
    states = np.random.default_rng(3).normal(0.0, 3.0, size=(1000, agent.obs_dim))
    expected = np.array([agent.act(s, explore=False) for s in states])
    _, err = mean_and_error(agent, states)
    for eps, fits in [(agent.sac_actor()["norm_eps"], True), (1e-5, False)]:
        actor = agent.sac_actor()
        actor["norm_eps"] = eps
        model = policy_model(actor, agent.obs_dim, agent.act_dim, None, {})
        (tmp_path / "policy.onnx").write_bytes(model.SerializeToString())
        diff = np.abs(onnx_actions(tmp_path / "policy.onnx", states) - expected)
        assert (not outside(agent, diff, err)) == fits, (eps, diff.max())


def test_without_an_environment_the_output_is_the_learners_own_action(tmp_path: Path) -> None:
    agent = felis.Agent("sac", 3, 2, seed=0, action_bound=4.0)
    path = felis.export_policy(agent, tmp_path / "policy.onnx")
    states = np.random.default_rng(2).normal(0, 50, size=(20, 3))
    got = onnx_actions(path, states)
    expected = np.array([agent.act(s, explore=False) for s in states])
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)


# -- bad input ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "fmt", "message"),
    [
        ("policy.onnx", "tflite", "no export format 'tflite': the formats are npz, onnx"),
        ("policy.txt", None, "the policy file must end in .npz or .onnx, got 'policy.txt'"),
        ("policy.npz", "onnx", "an onnx policy is a .onnx file, got 'policy.npz'"),
        ("policy.onnx", "npz", "an npz policy is a .npz file, got 'policy.onnx'"),
    ],
)
def test_a_format_or_suffix_that_does_not_fit_is_refused(tmp_path, name, fmt, message) -> None:
    agent = felis.Agent("bac", 3, 1, seed=0)
    with pytest.raises(FelisError, match=message):
        felis.export_policy(agent, tmp_path / name, format=fmt)
    assert list(tmp_path.iterdir()) == []


def test_a_corrupt_source_is_refused_and_the_old_file_kept(tmp_path: Path, capsys) -> None:
    corrupt = tmp_path / "step-000000000300.ckpt"
    corrupt.write_bytes(b"not a checkpoint" * 8)
    old = tmp_path / "policy.onnx"
    old.write_bytes(b"the policy exported before")
    with pytest.raises(FelisError, match="no policy to export: .*not a readable felis checkpoint"):
        felis.export_policy(corrupt, old)
    assert cli.main(["export", str(corrupt), "-o", str(old)]) == 2
    assert "felis: error: no policy to export" in capsys.readouterr().err
    assert old.read_bytes() == b"the policy exported before"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([corrupt.name, old.name])


def test_an_environment_of_other_sizes_is_refused(tmp_path: Path) -> None:
    agent = felis.Agent("sac", 3, 1, seed=0)
    with pytest.raises(FelisError, match="3 observations and 1 actions; felis/HalfCheetah-v0 has"):
        felis.export_policy(agent, tmp_path / "policy.onnx", env=envs.HALF_CHEETAH_ID)
    assert list(tmp_path.iterdir()) == []


def test_without_onnx_the_export_says_how_to_install_it(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "onnx", None)  # `import onnx` raises ImportError
    agent = felis.Agent("sac", 3, 1, seed=0)
    with pytest.raises(FelisError, match=r"needs the onnx package.*pip install 'felis\[onnx\]'"):
        felis.export_policy(agent, tmp_path / "policy.onnx")
    assert list(tmp_path.iterdir()) == []


def test_npz_stays_the_perceptrons_and_sends_sac_to_onnx(tmp_path: Path) -> None:
    agent = felis.Agent("replaying-bac", 3, 1, seed=0)
    felis.export_policy(agent, tmp_path / "policy.npz", format="npz")
    with np.load(tmp_path / "policy.npz") as policy:
        assert str(policy["algorithm"]) == "replaying-bac"
    with pytest.raises(FelisError, match="sac's policy is not an arctan perceptron.*--format onnx"):
        felis.export_policy(felis.Agent("sac", 3, 1, seed=0), tmp_path / "sac.npz")
