"""The baselines (SB3's ``sb3-sac``, ``sb3-td3``, ``sb3-ppo``; SBX's ``sbx-sac``, ``sbx-crossq``)
as felis runs:
their settings are checked without torch or JAX, felis's core never imports them, and (with the
``baselines`` extra, and ``sbx`` for SBX's) a short run writes a run folder that resumes and
that evaluate, render, plot and the paper's analysis read."""

from __future__ import annotations

import csv
import importlib.util
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import felis
from felis import cli
from felis.baselines.policy import load_policy
from felis.baselines.settings import FIXED, defaults
from felis.baselines.store import (
    Sb3Checkpoint,
    Sb3Store,
    read_sb3_checkpoint,
    write_sb3_checkpoint,
)
from felis.config import Config, ConfigError, load_config
from felis.errors import FelisError, FelisWarning
from felis.experiments.analysis import load_run
from felis.runs import policy_source

HAVE_SB3 = importlib.util.find_spec("stable_baselines3") is not None
needs_sb3 = pytest.mark.skipif(
    not HAVE_SB3, reason="stable-baselines3 is not installed (pip install 'felis[baselines]')"
)
HAVE_SBX = HAVE_SB3 and all(importlib.util.find_spec(m) is not None for m in ("sbx", "jax"))
needs_sbx = pytest.mark.skipif(
    not HAVE_SBX, reason="sbx-rl and JAX are not installed (pip install 'felis[sbx]')"
)
#: The two SACs, each where its library is installed.
SACS = [pytest.param("sb3-sac", marks=needs_sb3), pytest.param("sbx-sac", marks=needs_sbx)]
#: The library versions each writes to config.toml.
LIBRARY_VERSIONS = {
    "sb3-sac": ("torch", "stable_baselines3"),
    "sbx-sac": ("torch", "stable_baselines3", "sbx", "jax", "jaxlib", "flax", "optax"),
}

# Pendulum-v1: 200 steps (10 robot seconds) a trial; small networks' worth of updates.
SMALL: dict[str, float] = dict(learning_starts=100, batch_size=32, buffer_size=5000)


def test_importing_felis_and_its_commands_imports_no_torch() -> None:
    code = (
        "import sys, felis, felis.cli, felis.baselines.training, felis.baselines.policy; "
        "import felis.baselines.libraries; felis.cli.build_parser(); "
        "print(sorted(m for m in ('torch', 'stable_baselines3', 'jax', 'sbx', 'flax') "
        "if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def _without_sb3(argv: list[str], module: str = "stable_baselines3") -> Any:
    """`felis ARGV` with `module` made unimportable, as on a core install."""
    code = (
        f"import sys; sys.modules[{module!r}] = None; from felis.cli import main; "
        f"sys.exit(main({argv!r}))"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_without_the_extra_a_baseline_is_a_one_line_error(tmp_path: Path) -> None:
    run = str(tmp_path / "run")
    done = _without_sb3(
        ["train", "--algorithm", "sb3-sac", "--env", "Pendulum-v1", "--steps", "10"]
        + ["--run-dir", run, "--progress", "none"]
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        "felis: error: the SB3 baselines need stable-baselines3 and torch: "
        "pip install 'felis[baselines]'"
    ]
    assert not (tmp_path / "run").exists()


def test_without_jax_sbx_sac_is_a_one_line_error(tmp_path: Path) -> None:
    run = str(tmp_path / "run")
    done = _without_sb3(
        ["train", "--algorithm", "sbx-sac", "--env", "Pendulum-v1", "--steps", "10"]
        + ["--run-dir", run, "--progress", "none"],
        module="jax",
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        "felis: error: the SBX baselines need sbx-rl and JAX: pip install 'felis[sbx]'"
    ]
    assert not (tmp_path / "run").exists()


def test_a_baselines_own_settings_pass() -> None:
    Config(algorithm="sb3-td3", settings={"policy_delay": 3, "gamma": 0.98}).validate()
    Config(algorithm="sbx-sac", settings={"gradient_steps": 4, "jax_threads": 2}).validate()


@pytest.mark.parametrize(
    ("algorithm", "settings", "error"),
    [
        ("sb3-sac", {"c0": 30}, "sb3-sac has no setting 'c0'"),
        ("sb3-ppo", {"buffer_size": 10}, "sb3-ppo has no setting 'buffer_size'"),
        ("sb3-sac", {"batch_size": 0}, "batch_size of sb3-sac must be a whole number >= 1"),
        ("sb3-sac", {"gamma": 1.5}, r"gamma of sb3-sac must be in \(0, 1\]"),
        # SBX's SAC: JAX's threads, not torch's; SB3's SAC the other way round
        ("sbx-sac", {"torch_threads": 1}, "sbx-sac has no setting 'torch_threads'"),
        ("sb3-sac", {"jax_threads": 1}, "sb3-sac has no setting 'jax_threads'"),
        ("sbx-sac", {"jax_threads": 0}, "jax_threads of sbx-sac must be a whole number >= 1"),
        # felis's learners do not take the baselines' settings.
        (
            "sac",
            {"learning_rate": 1e-3},
            r"'learning_rate' is not a setting of sac \(a setting of sb3-sac, .*its settings are: "
            "actor_hidden",
        ),
    ],
)
def test_baseline_settings_are_checked_against_their_own_table(
    algorithm: Any, settings: dict[str, float], error: str
) -> None:
    with pytest.raises(ConfigError, match=error):
        Config(algorithm=algorithm, settings=settings).validate()


def test_the_defaults_are_rl_zoo3_halfcheetah() -> None:
    assert defaults("sb3-sac")["learning_starts"] == 10_000
    assert defaults("sb3-td3")["learning_rate"] == 1e-3
    assert defaults("sb3-ppo")["n_steps"] == 512
    assert all(d["torch_threads"] == 1 for d in map(defaults, ("sb3-sac", "sb3-td3", "sb3-ppo")))
    # SBX's SAC: SB3's SAC's values, one JAX thread for one torch thread
    sbx, sb3 = defaults("sbx-sac"), defaults("sb3-sac")
    assert sbx.pop("jax_threads") == 1 and sb3.pop("torch_threads") == 1
    assert sbx == sb3
    assert FIXED["sbx-sac"] == {**FIXED["sb3-sac"], "policy_delay": 1}


def test_the_cli_takes_baseline_flags_and_rejects_the_real_time_clock(tmp_path: Path) -> None:
    args = cli.build_parser().parse_args(
        ["train", "--algorithm", "sb3-td3", "--policy-delay", "3", "--learning-rate", "0.01"]
    )
    config = cli.train._config_from(args)
    assert config.settings == {"policy_delay": 3, "learning_rate": 0.01}
    args = cli.build_parser().parse_args(
        ["train", "--algorithm", "sbx-sac", "--gradient-steps", "4", "--jax-threads", "2"]
    )
    assert cli.train._config_from(args).settings == {"gradient_steps": 4, "jax_threads": 2}
    code = cli.main(
        ["train", "--algorithm", "sb3-sac", "--clock", "real-time", "--env", "Pendulum-v1"]
        + ["--steps", "10", "--run-dir", str(tmp_path / "run"), "--progress", "none"]
    )
    assert code == 2
    assert not (tmp_path / "run").exists()


def _rows(run: Path) -> list[dict[str, str]]:
    with open(run / "trials.csv", newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("algorithm", SACS)
def test_a_short_sac_run_writes_a_run_folder_that_resumes(tmp_path: Path, algorithm: str) -> None:
    run = tmp_path / "sac"
    result = felis.train(
        algorithm=algorithm,
        env="Pendulum-v1",
        steps=400,
        checkpoint_minutes=0.1,  # 6 robot seconds: a checkpoint at each trial's end
        settings=SMALL,
        run_dir=run,
    )
    assert (result.steps, len(result.trials), result.stopped) == (400, 2, "budget")
    assert result.replays == 400 - 100  # one update a step after learning_starts
    assert result.wall_time_per_step > 0 and result.real_time_factor > 0
    config = load_config(run / "config.toml", spelt_out=True)
    assert config.settings == {**defaults(algorithm), **SMALL}
    text = (run / "config.toml").read_text()
    assert all(f"\n{name} = " in text for name in LIBRARY_VERSIONS[algorithm])
    assert f"[versions.{algorithm[:3]}_fixed]" in text
    rows = _rows(run)
    assert [r["trial"] for r in rows] == ["1", "2"]
    assert [float(r["robot_time"]) for r in rows] == [10.0, 20.0]
    # SB3 updates after a step's callback: the first trial's 99 follow its steps 101-199.
    assert [int(r["replays"]) for r in rows] == [99, 200]
    assert all(r["mean_k"] == "nan" and r["deadline_misses"] == "0" for r in rows)
    assert all(float(r["wall_time"]) > 0 for r in rows)
    assert [p.name for p in Sb3Store(run / "checkpoints").paths()] == [
        "step-000000000200.sb3",
        "step-000000000400.sb3",
    ]
    first = read_sb3_checkpoint(run / "checkpoints" / "step-000000000400.sb3").counters
    assert (first["steps"], first["trials"], first["buffer_size"]) == (400, 2, 400)

    more = felis.resume(run, steps=600)
    assert (more.steps, len(more.trials), more.replays) == (600, 1, 200)
    counters = read_sb3_checkpoint(run / "checkpoints" / "step-000000000600.sb3").counters
    assert (counters["steps"], counters["trials"], counters["buffer_size"]) == (600, 3, 600)
    assert counters["updates"] == 500
    assert counters["wall_time"] > first["wall_time"]
    resumed = _rows(run)
    assert resumed[:2] == rows  # the old rows as they were
    assert (resumed[2]["trial"], float(resumed[2]["robot_time"])) == ("3", 30.0)
    assert load_config(run / "config.toml", spelt_out=True).steps == 600

    # Back from an older checkpoint: trials.csv is cut to its trials, then continues.
    for path in Sb3Store(run / "checkpoints").paths()[1:]:
        path.unlink()
    again = felis.resume(run)
    assert (again.steps, len(again.trials)) == (600, 2)
    assert [r["trial"] for r in _rows(run)] == ["1", "2", "3"]
    assert _rows(run)[0] == rows[0]

    # Read by evaluate, plot and the paper's analysis, unchanged.
    evaluation = felis.evaluate(run, trials=2, max_steps=50)
    assert [t.steps for t in evaluation.trials] == [50, 50]
    assert np.isfinite(evaluation.mean_reward)
    figure = felis.learning_curves([run], window=2)
    assert len(figure.axes[0].lines) == 1
    loaded = load_run(run)
    assert loaded.robot_hours == pytest.approx(30.0 / 3600)
    assert cli.main(["evaluate", str(run), "--trials", "1", "--max-steps", "20"]) == 0
    assert cli.main(["plot", str(run), "-o", str(tmp_path / "curve.png"), "--window", "2"]) == 0
    assert (tmp_path / "curve.png").stat().st_size > 0


@needs_sb3
def test_a_resume_past_the_budget_and_a_damaged_model_are_one_line_errors(
    tmp_path: Path, capsys
) -> None:
    run = tmp_path / "sac"
    felis.train(algorithm="sb3-sac", env="Pendulum-v1", steps=200, settings=SMALL, run_dir=run)
    files = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert cli.main(["train", "--resume", str(run), "--steps", "100"]) == 2
    assert "is at step 200 already, past the new budget of 100 steps" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == files
    # SB3's own model inside an intact checkpoint file, damaged.
    path = Sb3Store(run / "checkpoints").paths()[-1]
    checkpoint = read_sb3_checkpoint(path)
    write_sb3_checkpoint(path, Sb3Checkpoint(checkpoint.counters, b"not a zip", None))
    with pytest.raises(felis.CheckpointError, match="SB3 cannot load the model"):
        felis.evaluate(run, trials=1, max_steps=10)
    assert cli.main(["evaluate", str(run), "--trials", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("felis: error:") and "Traceback" not in err


@needs_sb3
def test_a_checkpoint_whose_model_sb3_cannot_load_is_passed_over(tmp_path: Path) -> None:
    run = tmp_path / "sac"
    felis.train(
        algorithm="sb3-sac",
        env="Pendulum-v1",
        steps=400,
        checkpoint_minutes=0.1,  # checkpoints at steps 200 and 400
        settings=SMALL,
        run_dir=run,
    )
    older, newest = Sb3Store(run / "checkpoints").paths()
    checkpoint = read_sb3_checkpoint(newest)
    write_sb3_checkpoint(newest, Sb3Checkpoint(checkpoint.counters, b"not a zip", None))
    with pytest.warns(FelisWarning, match=f"SB3 cannot load.*using the older {older.name}"):
        assert load_policy(run / "checkpoints", None)[2] == 200  # the older one's policy
    with pytest.warns(FelisWarning, match=f"using the older {older.name}"):
        assert np.isfinite(felis.evaluate(run, trials=1, max_steps=10).mean_reward)
    with pytest.warns(FelisWarning, match=f"using the older {older.name}"):
        more = felis.resume(run, steps=600)
    # From step 200: trials.csv cut to the checkpoint's one trial, then two more.
    assert (more.steps, len(more.trials)) == (600, 2)
    assert [r["trial"] for r in _rows(run)] == ["1", "2", "3"]
    assert read_sb3_checkpoint(Sb3Store(run / "checkpoints").paths()[-1]).counters["steps"] == 600


@pytest.mark.parametrize("algorithm", SACS)
def test_the_policy_is_the_models_deterministic_action(tmp_path: Path, algorithm: str) -> None:
    run = tmp_path / "sac"
    result = felis.train(
        algorithm=algorithm, env="Pendulum-v1", steps=200, settings=SMALL, run_dir=run
    )
    policy, config, steps = policy_source(run)
    assert config is not None and (config.algorithm, steps) == (algorithm, 200)
    state = np.array([0.3, -0.2, 0.5])
    model = result.agent.model  # type: ignore[attr-defined]  # an Sb3Policy
    expected, _ = model.predict(state, deterministic=True)
    np.testing.assert_array_equal(policy.act(state, explore=False), expected)
    with pytest.raises(FelisError, match="felis export"):
        felis.export_policy(run, tmp_path / "p.npz")


def test_crossq_takes_sbxs_own_defaults_but_the_replay_buffers_of_the_others() -> None:
    crossq, sac = defaults("sbx-crossq"), defaults("sbx-sac")
    assert (crossq["learning_rate"], crossq["policy_delay"]) == (1e-3, 3)
    assert (crossq["actor_hidden"], crossq["critic_hidden"]) == (256, 1024)
    assert "tau" not in crossq  # no target networks
    shared = ("buffer_size", "learning_starts", "batch_size", "gamma", "train_freq")
    assert all(crossq[name] == sac[name] for name in (*shared, "gradient_steps", "jax_threads"))


@needs_sbx
def test_crossq_is_built_with_its_settings_and_resumes(tmp_path: Path) -> None:
    import inspect

    import sbx

    own = inspect.signature(sbx.CrossQ).parameters  # SBX's defaults, as felis's table says
    assert own["learning_rate"].default == defaults("sbx-crossq")["learning_rate"]
    assert own["policy_delay"].default == defaults("sbx-crossq")["policy_delay"]
    run = tmp_path / "crossq"
    widths = dict(actor_hidden=16, critic_hidden=24, policy_delay=2)
    result = felis.train(
        algorithm="sbx-crossq",
        env="Pendulum-v1",
        steps=200,
        settings={**SMALL, **widths},
        run_dir=run,
    )
    model = result.agent.model  # type: ignore[attr-defined]  # an Sb3Policy
    assert type(model).__name__ == "CrossQ" and model.policy_delay == 2
    assert (model.policy.net_arch_pi, model.policy.net_arch_qf) == ([16, 16], [24, 24])
    assert result.replays == 200 - 100
    text = (run / "config.toml").read_text()
    assert "[versions.sbx_fixed]" in text and 'adam_b1 = "0.5"' in text
    more = felis.resume(run, steps=400)
    assert (more.steps, more.replays) == (400, 200)
    assert [r["trial"] for r in _rows(run)] == ["1", "2"]
    assert np.isfinite(felis.evaluate(run, trials=1, max_steps=20).mean_reward)


@needs_sb3
@pytest.mark.parametrize(
    ("algorithm", "settings"),
    [
        ("sb3-td3", SMALL),
        ("sb3-ppo", dict(n_steps=64, batch_size=32, n_epochs=2)),
    ],
)
def test_td3_and_ppo_train_and_resume(tmp_path: Path, algorithm: str, settings: Any) -> None:
    run = tmp_path / algorithm
    first = felis.train(
        algorithm=algorithm, env="Pendulum-v1", steps=200, settings=settings, run_dir=run
    )
    assert first.replays > 0 and len(first.trials) == 1
    more = felis.resume(run, steps=600)
    # PPO collects whole rollouts of n_steps: past the budget, to a multiple of 64 for PPO.
    assert more.steps == (600 if algorithm == "sb3-td3" else 640)
    assert [r["trial"] for r in _rows(run)][:2] == ["1", "2"]


@pytest.mark.parametrize("algorithm", SACS)
def test_render_draws_a_halfcheetah_baseline(tmp_path: Path, algorithm: str) -> None:
    run = tmp_path / "cheetah"
    # No update within the budget: the run is a few seconds.
    felis.train(algorithm=algorithm, steps=100, settings={"learning_starts": 1000}, run_dir=run)
    code = cli.main(
        [
            "render",
            str(run),
            "--no-video",
            "--seconds",
            "0.3",
            "--filmstrip",
            str(tmp_path / "f.png"),
        ]
    )
    assert code == 0
    assert (tmp_path / "f.png").stat().st_size > 0


def test_reproduce_baselines_without_the_extra_stops_before_any_run(tmp_path: Path) -> None:
    done = _without_sb3(
        ["reproduce", "baselines", "--scale", "0.001", "--seeds", "1", "--sweep-dir"]
        + [str(tmp_path / "sweep"), "--results-dir", str(tmp_path / "out")]
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        "felis: error: the SB3 baselines need stable-baselines3 and torch: "
        "pip install 'felis[baselines]' (or --learners felis: felis's runs alone)"
    ]
    assert not (tmp_path / "sweep").exists() and not (tmp_path / "out").exists()


@needs_sb3
def test_a_sweep_resumes_an_sb3_run_from_its_checkpoint(tmp_path: Path) -> None:
    from felis.experiments.sweep import RunSpec, execute

    config = Config(algorithm="sb3-sac", env="Pendulum-v1", steps=200, settings=SMALL)
    run = tmp_path / "run"
    assert execute(RunSpec("sac", config, snapshot_steps=(150,)), run).state == "finished"
    longer = RunSpec("sac", config.replace(steps=400), snapshot_steps=(150, 300))
    assert execute(longer, run).state == "finished"
    # Resumed, not started over: the first session's last checkpoint is still there (the
    # last 3 are kept: 150 is gone).
    steps = [p.name for p in Sb3Store(run / "checkpoints").paths()]
    assert steps == ["step-000000000200.sb3", "step-000000000300.sb3", "step-000000000400.sb3"]
    assert [r["trial"] for r in _rows(run)] == ["1", "2"]
    # The snapshots: SB3's checkpoints mid-trial, at the very steps asked.
    snapshots = sorted(p.name for p in (run / "snapshots").iterdir())
    assert snapshots == ["agent-150steps.sb3", "agent-300steps.sb3"]
    counters = read_sb3_checkpoint(run / "snapshots" / "agent-150steps.sb3").counters
    assert (counters["steps"], counters["trials"]) == (150, 0)


@needs_sb3
@needs_sbx
def test_a_tiny_run_of_reproduce_baselines_sb3_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import json

    from felis.experiments import mean_action

    monkeypatch.chdir(Path(__file__).resolve().parent.parent)  # the paper's committed CSVs
    monkeypatch.setattr(mean_action, "EPISODES", 2)  # 10 at full scale
    # 0.004: 1440 steps on felis/HalfCheetah-v0 (two trials of 5 s), 1200 on HalfCheetah-v5
    # (one episode of 1000)
    args = ["reproduce", "baselines", "--learners", "sb3", "--scale", "0.004", "--seeds", "1"]
    args += ["--sweep-dir", str(tmp_path / "sweep"), "--results-dir", str(tmp_path / "out")]
    assert cli.main([*args, "--workers", "1"]) == 0
    runs, out = tmp_path / "sweep" / "runs", tmp_path / "out"
    for name in ("sb3-sac-v0-seed0", "sb3-td3-v0-seed0", "sbx-sac-v0-seed0", "sb3-sac-v5-seed0"):
        assert (out / "runs" / f"{name}.csv.gz").stat().st_size > 100
        cache = json.loads((runs / name / "snapshots" / "evaluations.json").read_text())
        # SB3 keeps its agent at the very step, mid-trial
        assert {k: v["taken_at"] for k, v in cache.items()} == {
            "agent-400steps.sb3": 400,
            "agent-1200steps.sb3": 1200,
        }
        assert all(v["episodes"] == 2 for v in cache.values())
    table = (out / "results.md").read_text()
    assert table.count("| SB3 SAC | 1 | 0/1 |") == 2 and "| SB3 TD3 | 1 | 0/1 |" in table
    assert "| SBX SAC (1 seed: for speed) | 1 | 0/1 |" in table  # a row of its own
    assert "replaying-bac-c0-30-v5-seed0" in table  # felis's runs, not run here: listed

    def no_evaluation(*args: object, **kwargs: object) -> None:
        raise AssertionError("a cached snapshot was evaluated again")

    monkeypatch.setattr(mean_action, "evaluate", no_evaluation)
    assert cli.main(args) == 0
    status = json.loads((tmp_path / "sweep" / "status.json").read_text())
    assert {v["state"] for v in status.values()} == {"skipped"}


_BUSY_THREADS = """
import os, sys, time
from felis.baselines.libraries import start_jax
allowed = os.sched_getaffinity(0)
start_jax(int(sys.argv[1]))
import jax, jax.numpy as jnp

def ticks():  # CPU time of each thread of this process, in clock ticks
    out = {}
    for task in os.listdir("/proc/self/task"):
        fields = open(f"/proc/self/task/{task}/stat").read().rsplit(")", 1)[1].split()
        out[task] = int(fields[11]) + int(fields[12])
    return out

def loss(w, x):
    for layer in w:
        x = jnp.tanh(x @ layer)
    return (x ** 2).sum()

grad = jax.jit(jax.grad(loss))
w = [jnp.full((512, 512), 0.01) for _ in range(3)]
x = jnp.ones((512, 512))
grad(w, x)[0].block_until_ready()  # compiled before the count
before, t0 = ticks(), time.perf_counter()
while time.perf_counter() - t0 < 2.0:
    grad(w, x)[0].block_until_ready()
used = sorted((t - before.get(k, 0) for k, t in ticks().items()), reverse=True)
print(used[0] / sum(used), os.sched_getaffinity(0) == allowed)
"""


@needs_sbx
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="CPU affinity: Linux only")
def test_jax_computes_on_one_thread_and_the_process_keeps_its_cpus() -> None:
    from felis.baselines.libraries import start_jax

    done = subprocess.run(
        [sys.executable, "-c", _BUSY_THREADS, "1"], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    share, kept = done.stdout.split()
    # One thread did (nearly) all the work: without the limit, XLA spreads a 512x512 product
    # over a thread per core (each under half of the work on 2 cores).
    assert float(share) > 0.8
    assert kept == "True"  # the affinity held during the start was given back
    start_jax(1)  # in this process: once, then the same count again is fine
    with pytest.raises(FelisError, match="JAX already runs with jax_threads = 1 in this"):
        start_jax(2)
