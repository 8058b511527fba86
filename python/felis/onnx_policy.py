"""The ONNX model of a policy's mean action, the action adapter and the clip inside it.

The model has one input and one output, both float32 with a batch dimension of any size:

- ``state``: ``[N, obs_dim]``, the environment's states;
- ``action``: ``[N, act_dim]``, the action the environment receives for each.

Its graph is the actor's mean action in float32, then, where the policy was exported for an
environment, the action adapter: for an environment behind :class:`felis.envs.ScaleAction`
``clip(center + halfwidth * a / scale, low, high)``, for one whose actions are the learner's own
(felis/HalfCheetah-v0, in the paper's units) ``clip(a, low, high)`` with that environment's
bounds. The model is built with the ``onnx`` package's helper API (the ``onnx`` extra); any
ONNX runtime runs it (opset :data:`OPSET`, IR version :data:`IR_VERSION`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from felis.errors import FelisError

if TYPE_CHECKING:
    from felis._core import PolicyParameters, SacActor

__all__ = ["INPUT", "IR_VERSION", "OPSET", "OUTPUT", "ActionAdapter", "policy_model"]

INPUT, OUTPUT = "state", "action"
#: Opset 17 and IR version 8 (ONNX 1.12, 2022): older runtimes on robots load the model too.
OPSET, IR_VERSION = 17, 8


@dataclass(frozen=True)
class ActionAdapter:
    """From the learner's action ``a`` to the environment's: ``clip(center + per_unit * a,
    low, high)``, or ``clip(a, low, high)`` where ``per_unit`` and ``center`` are None."""

    low: np.ndarray
    high: np.ndarray
    center: np.ndarray | None = None
    per_unit: np.ndarray | None = None


def _onnx() -> Any:
    try:
        import onnx
    except ImportError:
        raise FelisError(
            "an ONNX policy needs the onnx package, which is not installed: "
            "pip install 'felis[onnx]' (or pip install onnx), or export --format npz"
        ) from None
    return onnx


class _Graph:
    """The nodes and constants of a graph as it is built, each value named by the step that
    makes it."""

    def __init__(self, onnx: Any) -> None:
        self.onnx = onnx
        self.nodes: list[Any] = []
        self.constants: list[Any] = []

    def constant(self, name: str, value: Any) -> str:
        array = np.asarray(value, dtype=np.float32)
        self.constants.append(self.onnx.numpy_helper.from_array(array, name))
        return name

    def op(self, op_type: str, name: str, *inputs: str) -> str:
        self.nodes.append(self.onnx.helper.make_node(op_type, list(inputs), [name], name=name))
        return name

    def affine(self, x: str, name: str, weight: Any, bias: Any) -> str:
        """``x @ weight + bias``, weight ``(n_in, n_out)``."""
        w, b = self.constant(f"{name}.weight", weight), self.constant(f"{name}.bias", bias)
        return self.op("Gemm", name, x, w, b)


def _perceptron(g: _Graph, x: str, params: PolicyParameters) -> str:
    # mu(s) = output @ [atan([s, 1] @ hidden), 1]: the bias row and column last.
    hidden, output = params["hidden"], params["output"]
    h = g.op("Atan", "hidden", g.affine(x, "hidden.linear", hidden[:-1], hidden[-1]))
    return g.affine(h, "mean", output[:, :-1].T, output[:, -1])


def _sac(g: _Graph, x: str, actor: SacActor) -> str:
    # As the Rust actor in evaluation: x <- gain * ((x - mean) * (1 / sqrt(var + eps))) + bias
    # with batch normalisation, x <- x @ W + b, ReLU after the hidden layers; tanh(x) * bound.
    eps = np.float32(actor["norm_eps"])
    layers = actor["layers"]
    for i, layer in enumerate(layers):
        name = f"layer{i}"
        norm = layer["input_norm"]
        if norm is not None:
            # 1 / sqrt(var + eps) in float32, the constant the Rust computes.
            inv_std = np.float32(1) / np.sqrt(norm["var"] + eps)
            x = g.op("Sub", f"{name}.centred", x, g.constant(f"{name}.norm.mean", norm["mean"]))
            x = g.op("Mul", f"{name}.scaled", x, g.constant(f"{name}.norm.inv_std", inv_std))
            x = g.op("Mul", f"{name}.gained", x, g.constant(f"{name}.norm.gain", norm["gain"]))
            x = g.op("Add", f"{name}.normed", x, g.constant(f"{name}.norm.bias", norm["bias"]))
        x = g.affine(x, f"{name}.linear", layer["weight"], layer["bias"])
        if i + 1 < len(layers):
            x = g.op("Relu", f"{name}.relu", x)
    x = g.op("Tanh", "squashed", x)
    return g.op("Mul", "mean", x, g.constant("action_bound", actor["action_bound"]))


def _adapt(g: _Graph, a: str, adapter: ActionAdapter) -> str:
    if adapter.per_unit is not None and adapter.center is not None:
        a = g.op("Mul", "adapter.scaled", a, g.constant("adapter.per_unit", adapter.per_unit))
        a = g.op("Add", "adapter.moved", a, g.constant("adapter.center", adapter.center))
    a = g.op("Min", "adapter.below_high", a, g.constant("adapter.high", adapter.high))
    return g.op("Max", OUTPUT, a, g.constant("adapter.low", adapter.low))


def policy_model(
    actor: PolicyParameters | SacActor,
    obs_dim: int,
    act_dim: int,
    adapter: ActionAdapter | None,
    metadata: dict[str, str],
) -> Any:
    """The checked ``onnx.ModelProto`` of the mean action of ``actor`` (an arctan perceptron's
    :meth:`~felis.Agent.policy_parameters` or :meth:`~felis.Agent.sac_actor`) followed by
    ``adapter`` where there is one; ``metadata`` goes into the model's metadata properties.

    Raises:
        FelisError: the onnx package is not installed.
    """
    onnx = _onnx()
    helper = onnx.helper
    g = _Graph(onnx)
    if "layers" in actor:
        mean = _sac(g, INPUT, cast("SacActor", actor))
    else:
        mean = _perceptron(g, INPUT, actor)
    if adapter is None:
        g.op("Identity", OUTPUT, mean)
    else:
        _adapt(g, mean, adapter)
    f32 = onnx.TensorProto.FLOAT
    graph = helper.make_graph(
        g.nodes,
        "felis_policy",
        [helper.make_tensor_value_info(INPUT, f32, ["N", obs_dim])],
        [helper.make_tensor_value_info(OUTPUT, f32, ["N", act_dim])],
        initializer=g.constants,
    )
    graph.input[0].doc_string = "the environment's states, one a row"
    graph.output[0].doc_string = "the action the environment receives for each state"
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        ir_version=IR_VERSION,
        producer_name="felis",
        doc_string="the mean action of a felis policy, the action adapter and the clip inside",
    )
    helper.set_model_props(model, metadata)
    onnx.checker.check_model(model, full_check=True)
    return model
