"""The libraries behind the baselines, imported on first use: Stable-Baselines3 (torch) and SBX
(JAX), each with its one-line error when its extra is missing and with the run's CPU threads.

Why the threads are set here and only once for JAX: torch takes its thread count at any time
(``torch.set_num_threads``), but XLA sizes its CPU thread pool once, when JAX's CPU backend
starts in a process, from the CPUs the process may run on. The XLA flags that used to limit it
(``XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"``) left four
threads busy with jaxlib 0.10.2 on a 2-core Linux machine, so :func:`start_jax` holds the
starting thread to ``threads`` CPUs while the backend starts, then lets every thread started
meanwhile back onto all the process's CPUs: the pool keeps its size, the OS schedules it on any
core. That needs Linux's ``sched_setaffinity``; elsewhere JAX keeps its own thread count. JAX's
asynchronous dispatch is turned off too: it lets Python run ahead on another core while XLA
computes, and a learner that acts on each step's result gains little from it. (XLA compiles the
learner's update on several threads once, in a run's first seconds.)
"""

from __future__ import annotations

import os
import warnings
from typing import Any

from felis.baselines.settings import library
from felis.config import Config
from felis.errors import FelisError

__all__ = ["check_installed", "learners", "sb3", "sbx", "start_jax", "use_threads", "versions"]

_MISSING = {
    "sb3": "the SB3 baselines need stable-baselines3 and torch: pip install 'felis[baselines]'",
    "sbx": "the SBX baselines need sbx-rl and JAX: pip install 'felis[sbx]'",
}

#: JAX's CPU threads, once felis has started its backend in this process.
_jax_threads: int | None = None


def sb3() -> Any:
    """The ``stable_baselines3`` module; :class:`FelisError` if the extra is not installed."""
    try:
        import stable_baselines3
    except ImportError:
        raise FelisError(_MISSING["sb3"]) from None
    return stable_baselines3


def sbx() -> Any:
    """The ``sbx`` module (it imports SB3 and JAX); :class:`FelisError` without the extra."""
    try:
        import sbx as module
    except ImportError:
        raise FelisError(_MISSING["sbx"]) from None
    return module


def learners(algorithm: str) -> Any:
    """The module that holds the baseline ``algorithm``'s class: ``stable_baselines3`` or
    ``sbx``."""
    return sbx() if library(algorithm) == "sbx" else sb3()


def check_installed(algorithm: str) -> None:
    """Raises :class:`FelisError` unless the libraries of the baseline ``algorithm`` import."""
    learners(algorithm)
    sb3()  # every baseline's session uses SB3's callbacks (SBX's learners are built on them)
    import torch  # noqa: F401  # a broken torch fails here, not in the run


def start_jax(threads: int) -> None:
    """Starts JAX's CPU backend with ``threads`` threads (see the module's docstring), once per
    process; later calls with the same count do nothing.

    Raises:
        FelisError: felis started JAX in this process with another thread count.
    """
    global _jax_threads
    if _jax_threads is not None:
        if _jax_threads != threads:
            raise FelisError(
                f"JAX already runs with jax_threads = {_jax_threads} in this process and "
                f"cannot change: run a baseline with jax_threads = {threads} in a new process"
            )
        return
    import jax
    from jax._src import xla_bridge  # backends_are_initialized has no public name

    if xla_bridge.backends_are_initialized():
        warnings.warn(
            "JAX was started before felis could set its CPU threads: the run uses JAX's own",
            stacklevel=3,
        )
        _jax_threads = threads
        return
    jax.config.update("jax_platforms", "cpu")  # as the torch baselines: the CPU, never a GPU
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    if not hasattr(os, "sched_setaffinity"):
        jax.devices()
        _jax_threads = threads
        return
    allowed = os.sched_getaffinity(0)
    held = set(sorted(allowed)[: max(1, threads)])
    os.sched_setaffinity(0, held)  # this thread alone: the threads it starts inherit it
    try:
        jax.devices()  # starts the backend and its thread pool, sized to `held`
    finally:
        for task in os.listdir("/proc/self/task"):
            try:
                if os.sched_getaffinity(int(task)) == held:
                    os.sched_setaffinity(int(task), allowed)
            except OSError:  # a thread that has ended since
                pass
    _jax_threads = threads


def use_threads(config: Config) -> None:
    """Gives the baseline run of ``config`` its CPU threads (``torch_threads`` or
    ``jax_threads`` of its settings, one by default): small networks on several threads are
    slower than on one, the more so on a busy machine. Before any model is made or loaded."""
    if library(config.algorithm) == "sbx":
        sbx()  # the extra's one-line error first
        start_jax(int(config.settings.get("jax_threads", 1)))
    else:
        sb3()
        import torch

        torch.set_num_threads(int(config.settings.get("torch_threads", 1)))


def versions(algorithm: str) -> dict[str, str]:
    """The versions of the libraries a run of the baseline ``algorithm`` uses (config.toml)."""
    import torch

    own = {"torch": torch.__version__, "stable_baselines3": sb3().__version__}
    if library(algorithm) == "sb3":
        return own
    import flax
    import jax
    import jaxlib
    import optax

    return {
        **own,
        "sbx": sbx().__version__,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
    }
