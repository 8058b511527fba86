"""Faults in run folders: killed writes, no checkpoint yet, damaged checkpoints, config.toml and
trials.csv, checkpoints of another run, a missing renderer. Each gives one clear line (or a
warning and the way round it), never a traceback, and never loses a checkpointed run."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
import warnings
import zipfile
from pathlib import Path

import pytest
from test_train import FAST, train

import felis
from felis import cli
from felis.checkpoint import CheckpointStore, read_checkpoint, write_checkpoint
from felis.config import ConfigError, preset_config
from felis.errors import FelisError, FelisWarning


@pytest.fixture(scope="module")
def run900(tmp_path_factory) -> tuple[Path, bytes]:
    """A run of 900 steps with checkpoints at 300, 600 and 900, and its agent's bytes."""
    run_dir = tmp_path_factory.mktemp("faults") / "run"
    return run_dir, train(run_dir, 900).agent.to_bytes()


def copy(run: Path, tmp_path: Path, name: str = "copy") -> Path:
    target = tmp_path / name
    shutil.copytree(run, target)
    return target


def one_line_error(capsys, *argv: object) -> str:
    code = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    return err


def files(folder: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


# -- 3: writes killed midway -----------------------------------------------------------------
KILL_DURING = """
import contextlib, os, signal, sys
import felis, felis.atomic as atomic, felis.checkpoint as checkpoint

real = atomic.atomic_file

@contextlib.contextmanager
def killed(path):
    with real(path) as f:
        if path.name == sys.argv[2]:
            f.write(b"PK half a checkpoint")
            f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        yield f

atomic.atomic_file = checkpoint.atomic_file = killed
felis.train(steps=900, run_dir=sys.argv[1], settings={"c0": 3, "database_size": 2000},
            checkpoint_minutes=0.05, tensorboard=False)
"""


def kill_during_the_write_of(name: str, run: Path) -> None:
    """Trains a run in a process of its own, killed (SIGKILL) halfway through writing ``name``."""
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(KILL_DURING), str(run), name],
        capture_output=True,
        text=True,
    )
    assert done.returncode == -9, done.stderr


def test_a_checkpoint_write_killed_midway_trips_no_later_command(run900, tmp_path: Path) -> None:
    ref_dir, ref_bytes = run900
    run = tmp_path / "run"
    kill_during_the_write_of("step-000000000900.ckpt", run)
    leftovers = list((run / "checkpoints").glob(".step-000000000900.ckpt.tmp*"))
    assert len(leftovers) == 1, "the write was cut short"
    # Read-only commands pass over it (a write may be under way) ...
    assert len(felis.evaluate(run, trials=1, max_steps=20).trials) == 1
    written = felis.render_trial(run, filmstrip=tmp_path / "strip.png", seconds=0.2)
    assert written["filmstrip"].stat().st_size > 0
    assert leftovers[0].exists()
    # ... and the run continues from its last checkpoint, as if never killed.
    with pytest.warns(FelisWarning, match=f"removed the temporary files.*{leftovers[0].name}"):
        resumed = felis.resume(run, tensorboard=False)
    assert resumed.steps == 900 and resumed.agent.to_bytes() == ref_bytes
    assert not leftovers[0].exists()


def test_a_folder_whose_first_write_was_killed_takes_a_new_run(tmp_path: Path) -> None:
    run = tmp_path / "run"
    kill_during_the_write_of("config.toml", run)
    assert [p.name for p in run.iterdir()] and all(".tmp" in p.name for p in run.iterdir())
    assert train(run, 300).steps == 300, "no --force needed: nothing was there"
    assert not [p for p in run.iterdir() if ".tmp" in p.name]


def test_resume_removes_felis_leftovers_only_and_says_so(run900, tmp_path, capsys) -> None:
    run = copy(run900[0], tmp_path)
    felis_own = [
        run / ".trials.csv.tmp4242",
        run / "config.toml.tmp",  # the names of earlier felis
        run / "diagnostics.csv.tmp17",
        run / "checkpoints" / ".step-000000001200.ckpt.tmp4242",
    ]
    (run / "analysis").mkdir()
    users = [
        run / "notes.tmp",
        run / "results.tmp3",
        run / "analysis" / "results.tmp",
        run / "analysis" / ".trials.csv.tmp4242",  # a folder felis never writes in
        run / "checkpoints" / "mine.tmp",
    ]
    for path in felis_own + users:
        path.write_text("half a file")
    assert cli.main(["train", "--resume", str(run), "--steps", "1200"]) == 0
    err = capsys.readouterr().err
    assert [p for p in felis_own if p.exists()] == []
    assert all(p.read_text() == "half a file" for p in users), "the user's own files stay"
    removed = [line for line in err.splitlines() if "removed" in line]
    assert len(removed) == 1 and "felis: warning:" in removed[0], err
    assert all(str(p) in removed[0] for p in felis_own), err


def test_a_folder_of_a_users_tmp_files_is_not_taken_for_a_killed_first_write(
    tmp_path, capsys
) -> None:
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "notes.tmp").write_text("mine")
    err = one_line_error(capsys, "train", "--steps", "300", "--run-dir", folder)
    assert "not a felis run folder" in err
    assert (folder / "notes.tmp").read_text() == "mine"


# -- 4: killed before the first checkpoint ---------------------------------------------------
def test_a_run_without_trials_or_checkpoint_is_started_over_by_resume(
    run900, tmp_path, capsys
) -> None:
    ref_dir, ref_bytes = run900
    run = copy(ref_dir, tmp_path)
    for path in (run / "checkpoints").iterdir():
        path.unlink()  # as a kill before the first checkpoint and the first trial leaves it
    for log in ("trials.csv", "diagnostics.csv"):
        (run / log).write_text("")
    err = one_line_error(capsys, "train", "--run-dir", run, "--steps", "900")
    assert "has no checkpoint" in err and f"--resume {run}" in err and "--force" in err
    with pytest.warns(FelisWarning, match="no checkpoint.*starting it over"):
        result = felis.resume(run, tensorboard=False)
    assert result.steps == 900 and result.agent.to_bytes() == ref_bytes
    assert (run / "trials.csv").read_text() != ""


def test_a_run_with_trials_but_no_checkpoint_is_never_started_over(
    run900, tmp_path, capsys
) -> None:
    run = copy(run900[0], tmp_path)
    shutil.rmtree(run / "checkpoints")  # lost, or deleted by hand: trials.csv still has 1 trial
    before = files(run)
    err = one_line_error(capsys, "train", "--resume", run, "--robot-hours", "0.003")
    assert "trials.csv has 1 trial but" in err and "no checkpoint" in err, err
    assert "restore checkpoints/" in err and f"--run-dir {run} --force" in err, err
    with pytest.raises(felis.CheckpointError, match="has 1 trial but"):
        felis.resume(run, tensorboard=False)
    err = one_line_error(capsys, "train", "--run-dir", run, "--steps", "900")
    assert "has 1 trial but" in err and "--force" in err and "--resume" not in err, err
    assert files(run) == before, "nothing trained, nothing rewritten"


def test_a_run_with_only_damaged_checkpoints_is_never_started_over(run900, tmp_path) -> None:
    run = copy(run900[0], tmp_path)
    for path in (run / "checkpoints").iterdir():
        path.write_bytes(b"garbage")
    before = files(run)
    with pytest.raises(felis.CheckpointError, match="no intact checkpoint.*--force"):
        felis.resume(run)
    assert files(run) == before


# -- 5: a damaged newest checkpoint ----------------------------------------------------------
def test_a_damaged_newest_checkpoint_falls_back_to_the_newest_intact_one(
    run900, tmp_path: Path, capsys
) -> None:
    ref_dir, ref_bytes = run900
    run = copy(ref_dir, tmp_path)
    newest = run / "checkpoints" / "step-000000000900.ckpt"
    newest.write_bytes(newest.read_bytes()[:5000])  # cut short
    older = run / "checkpoints" / "step-000000000600.ckpt"
    with pytest.warns(FelisWarning, match="step-000000000900.*using the older step-000000000600"):
        evaluated = felis.evaluate(run, trials=1, max_steps=30)
    assert evaluated.as_dict() == felis.evaluate(older, trials=1, max_steps=30).as_dict()
    with pytest.warns(FelisWarning, match="using the older"):
        felis.render_trial(run, filmstrip=tmp_path / "strip.png", seconds=0.2)
    assert cli.main(["evaluate", str(run), "--trials", "1", "--max-steps", "10"]) == 0
    assert "felis: warning:" in capsys.readouterr().err
    with pytest.warns(FelisWarning, match="using the older"):
        resumed = felis.resume(run, tensorboard=False)
    # Resumed from step 600, with trials.csv rolled back to it: the same run to the bit.
    assert resumed.agent.to_bytes() == ref_bytes
    assert (run / "trials.csv").read_text().count("\n") == (
        (ref_dir / "trials.csv").read_text().count("\n")
    )
    latest = CheckpointStore(run / "checkpoints").latest()
    assert latest is not None and latest.name == "step-000000000900.ckpt"


def edit_raw_meta(path: Path, change) -> None:
    """Edits a checkpoint's checkpoint.json as JSON text would be, arrays still encoded."""
    with zipfile.ZipFile(path) as archive:
        meta = json.loads(archive.read("checkpoint.json"))
        agent_bytes = archive.read("agent.bin")
    change(meta)
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("checkpoint.json", json.dumps(meta))
        archive.writestr("agent.bin", agent_bytes)


@pytest.mark.parametrize(
    "change",
    [
        lambda m: m["runner"]["obs"].__setitem__("__ndarray__", "!!notb64"),
        lambda m: m["runner"]["obs"].__setitem__("shape", "[30]"),
        lambda m: m["runner"]["obs"].__setitem__("shape", [30]),
        lambda m: m["runner"]["obs"].__setitem__("dtype", "zz"),
        lambda m: m["runner"]["obs"].pop("dtype"),
        lambda m: m["env"]["state"].__setitem__("version", 7),  # the environment's own check
    ],
    ids=["base64", "shape-text", "shape", "dtype", "no-dtype", "env-state"],
)
def test_a_newest_checkpoint_with_a_bad_field_falls_back_too(change, run900, tmp_path) -> None:
    ref_dir, ref_bytes = run900
    run = copy(ref_dir, tmp_path)
    edit_raw_meta(run / "checkpoints" / "step-000000000900.ckpt", change)
    with pytest.warns(FelisWarning, match="step-000000000900.*using the older step-000000000600"):
        resumed = felis.resume(run, tensorboard=False)
    assert resumed.agent.to_bytes() == ref_bytes


def fnv1a(data: bytes) -> int:
    """The agent record's checksum (felis-core's codec.rs)."""
    h = 0xCBF29CE484222325
    for byte in data:
        h = ((h ^ byte) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def edit_agent_field(path: Path, at: int, value: int) -> None:
    """Writes the u64 `value` at byte `at` of a checkpoint's agent.bin, its checksum made
    consistent again: damage only the decoder's own checks can find."""
    with zipfile.ZipFile(path) as archive:
        meta = archive.read("checkpoint.json")
        agent = bytearray(archive.read("agent.bin"))
    agent[at : at + 8] = value.to_bytes(8, "little")
    agent[-8:] = fnv1a(bytes(agent[:-8])).to_bytes(8, "little")
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("checkpoint.json", meta)
        archive.writestr("agent.bin", bytes(agent))


def test_a_sac_checkpoint_with_an_edited_size_falls_back_to_an_older_one(tmp_path, capsys) -> None:
    settings = {**preset_config("crossq-small").settings, "learning_starts": 100}
    settings["database_size"] = 1000
    config = felis.Config(algorithm="sac", steps=400, settings=settings)
    run = tmp_path / "crossq"
    felis.train(config, run_dir=run, checkpoint_at=(200,), tensorboard=False)
    newest, older = run / "checkpoints" / "step-000000000400.ckpt", "step-000000000200"
    # After the magic bytes, the version and the name "sac" (its length, then its 3 bytes):
    # obs_dim, then act_dim.
    for at in (23, 31):
        edit_agent_field(newest, at, 2**63)
        with pytest.raises(felis.CheckpointError, match="corrupt.*use an earlier checkpoint"):
            felis.Agent.from_bytes(read_checkpoint(newest)[1])
    with pytest.warns(FelisWarning, match=f"step-000000000400.*using the older {older}"):
        felis.evaluate(run, trials=1, max_steps=20)
    assert cli.main(["evaluate", str(run), "--trials", "1", "--max-steps", "10"]) == 0
    err = capsys.readouterr().err
    assert "felis: warning:" in err and older in err and "Traceback" not in err, err
    with pytest.warns(FelisWarning, match=f"using the older {older}"):
        assert felis.resume(run, tensorboard=False).steps == 400


# -- 6: fields read from a run folder --------------------------------------------------------
def test_an_empty_config_toml_is_refused_and_never_rewritten(run900, tmp_path, capsys) -> None:
    run = copy(run900[0], tmp_path)
    (run / "config.toml").write_text("")
    before = files(run)
    err = one_line_error(capsys, "train", "--resume", run, "--steps", "2000")
    assert "config.toml is incomplete" in err and "run.algorithm" in err
    assert files(run) == before, "nothing rewritten, nothing trained"
    with pytest.raises(ConfigError, match="incomplete"):
        felis.evaluate(run, trials=1)
    (run / "config.toml").write_text("[run]\nalgorithm = 'replaying-bac'\n")
    with pytest.raises(ConfigError, match=r"run.env, run.seed, run.clock, run.robot_hours or"):
        felis.resume(run)


def edit_meta(path: Path, change) -> None:
    meta, agent_bytes = read_checkpoint(path)
    change(meta)
    write_checkpoint(path, meta, agent_bytes)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda m: m.pop("runner"), "has no runner.steps"),
        (lambda m: m.pop("env"), "has no env.kind"),
        (lambda m: m["runner"].__setitem__("steps", -5), "runner.steps = -5, not a whole number"),
        (lambda m: m["runner"].__setitem__("trials", "1"), "runner.trials = '1'"),
        (lambda m: m["env"].__setitem__("kind", "???"), r"env.kind = '\?\?\?'"),
        (
            lambda m: m["runner"].__setitem__("steps", 400),
            "at step 400.*but it holds .* at step 300",
        ),
    ],
)
def test_bad_checkpoint_fields_are_clear_errors(change, message, tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    felis.train(steps=300, run_dir=run, settings=FAST, tensorboard=False)
    edit_meta(run / "checkpoints" / "step-000000000300.ckpt", change)
    with pytest.raises(felis.CheckpointError, match=message):
        felis.resume(run, steps=600)
    assert "is damaged" in one_line_error(capsys, "evaluate", run)
    assert "steps = 300" in (run / "config.toml").read_text()


# -- 7: a damaged trials.csv -----------------------------------------------------------------
@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda text: b"\x00\xff\xfe garbage \x81" + text, "cannot read .*trials.csv"),
        (lambda text: b"trail,robot_tim" + text[14:], "trials.csv has a damaged header"),
        (lambda text: text.replace(b"\n1,", b"\n7,", 1), "trials.csv: row 1 is damaged"),
        (
            lambda text: text.replace(b"\n1,5.0,500,", b"\n1,5.0,500,abc", 1),
            "trials.csv is damaged: row 1 has mean_reward = 'abc.*not a number.*--force",
        ),
    ],
    ids=["bytes", "header", "renumbered", "text-in-a-number"],
)
def test_a_damaged_trials_csv_is_refused_before_training(
    damage, message, run900, tmp_path, capsys
) -> None:
    run = copy(run900[0], tmp_path)
    for path in sorted((run / "checkpoints").iterdir())[2:]:
        path.unlink()  # resume from step 600 (after trial 1), so there is something to train
    log = run / "trials.csv"
    log.write_bytes(damage(log.read_bytes()))
    before = files(run)
    err = one_line_error(capsys, "train", "--resume", run, "--steps", "1200")
    assert pytest.importorskip("re").search(message, err), err
    assert files(run) == before, "nothing trained, nothing rewritten"


def test_a_deleted_trials_csv_is_called_missing(run900, tmp_path, capsys) -> None:
    run = copy(run900[0], tmp_path)
    (run / "trials.csv").unlink()
    before = files(run)
    err = one_line_error(capsys, "train", "--resume", run, "--steps", "1200")
    assert "trials.csv is missing" in err and "1 trial" in err, err
    assert "damaged header" not in err and "restore it from a copy" in err and "--force" in err
    assert files(run) == before, "nothing trained, nothing written"


# -- 8: a renderer that is not installed -----------------------------------------------------
def test_render_of_a_classic_control_run_says_what_to_install(tmp_path, monkeypatch, capsys):
    run = tmp_path / "pendulum"
    felis.train(
        algorithm="bac", env="Pendulum-v1", steps=200, run_dir=run, tensorboard=False,
        settings={"actor_hidden": 8, "critic_hidden": 8},
    )  # fmt: skip
    monkeypatch.setitem(sys.modules, "pygame", None)  # as where pygame is not installed
    with pytest.raises(FelisError, match="pip install.*felis/HalfCheetah-v0"):
        felis.render_trial(run, filmstrip=tmp_path / "strip.png", seconds=0.5)
    err = one_line_error(capsys, "render", run, "--seconds", "0.5")
    assert "pygame" in err and "stick renderer draws only felis/HalfCheetah-v0" in err
    assert not (run / "trial.gif").exists()


# -- 9: a checkpoint of another run ----------------------------------------------------------
def test_a_foreign_checkpoint_is_refused_by_every_command(run900, tmp_path, capsys) -> None:
    run = copy(run900[0], tmp_path)
    other = tmp_path / "other"
    train(other, 300, seed=1)
    foreign = run / "checkpoints" / "step-000000001200.ckpt"
    shutil.copy(other / "checkpoints" / "step-000000000300.ckpt", foreign)
    for argv in (["evaluate", run], ["render", run], ["train", "--resume", run]):
        err = one_line_error(capsys, *argv)
        assert "is not a checkpoint of this run" in err and "seed = 1" in err, argv
    err = one_line_error(capsys, "evaluate", foreign)
    assert "is not a checkpoint of this run" in err
    # The run's own environment options are the ones evaluated, and checked.
    foreign.unlink()
    config = run / "config.toml"
    config.write_text(
        config.read_text().replace("[env_options]", "[env_options]\nfall_penalty = 1.0")
    )
    err = one_line_error(capsys, "evaluate", run)
    assert "env_options = {}" in err and "fall_penalty" in err


# -- 10: missed deadlines --------------------------------------------------------------------
def test_missed_deadlines_are_reported_and_warned_about_once() -> None:
    # Fake time that moves 1 ms at every look while the periods are 0.1 ms: every one overruns.
    now = [0.0]

    def late() -> float:
        now[0] += 1e-3
        return now[0]

    clock = felis.RealTimeClock(period=1e-4, now=late, sleep=lambda s: None)
    with pytest.warns(FelisWarning) as caught:
        result = felis.train(steps=2500, settings=FAST, clock=clock, tensorboard=False)
    assert [str(w.message) for w in caught] == [str(caught[0].message)], (
        "warned once, not at every trial"
    )
    assert "missed 100.0% of its deadlines" in str(caught[0].message)
    assert result.miss_share == 1.0 and result.replays == 0
    assert result.replays_due == sum(min(3, int(0.3 * t)) for t in range(1, 2501))
    # On time: no warning.
    on_time = [0.0]  # periods of 1 s: see test_real_time_clock_through_train
    clock = felis.RealTimeClock(
        period=1.0, now=lambda: on_time[0], sleep=lambda s: on_time.__setitem__(0, on_time[0] + s)
    )
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        result = felis.train(steps=1500, settings=FAST, clock=clock, tensorboard=False)
    assert [w for w in seen if issubclass(w.category, FelisWarning)] == []
    assert result.replays == result.replays_due and result.miss_share == 0.0


def test_progress_and_report_show_the_miss_share_and_replays_against_nu(capsys) -> None:
    from felis.progress import Progress
    from felis.trials import Trial

    progress = Progress(10_000, 0.01, mode="lines", real_time=True)
    progress.on_trial(
        Trial(trial=1, robot_time=5.0, steps=500, mean_reward=0.1, mean_speed=1.0,
              replays=320_000, mean_k=9.0, capped_share=0.0, mean_abs_d=1.0, wall_time=5.0,
              deadline_misses=30, replays_due=500_000)
    )  # fmt: skip
    assert "6.0% deadlines missed | 640 of nu(t) 1000 replays/step" in capsys.readouterr().err
    result = felis.TrainResult(
        agent=None, trials=[], run_dir=None, steps=1000, robot_time=10.0, wall_time=10.0,  # type: ignore[arg-type]
        stopped="budget", deadline_misses=55, replays=640_000, replays_due=1_000_000,
        clock="real-time", session_steps=1000, session_robot_time=10.0, session_wall_time=10.0,
    )  # fmt: skip
    cli.train._report(result, "runs/x")
    out = capsys.readouterr().out
    assert "missed 5.5% of the deadlines (55 of 1000), 640 of nu(t) 1000 replays per step" in out


def test_bench_reports_the_replays_due_in_real_time() -> None:
    result = felis.bench(robot_minutes=0.01, real_time_seconds=0.2)
    real = result["real_time"]
    assert real["replays_due_per_step"] == 100.0, "nu(t) saturated at c0 = 100"
    assert real["replays_per_step"] <= real["replays_due_per_step"]
    assert 0.0 <= real["miss_share"] <= 1.0
