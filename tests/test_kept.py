"""Finished runs kept in a results folder (felis.experiments.kept): kept with their config,
versions, budget and mean actions, and read back only for a run of the same config."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

from felis.config import Config
from felis.errors import FelisError
from felis.experiments.kept import check_keepable, keep, kept, run_versions
from felis.experiments.mean_action import MeanAction
from felis.experiments.sweep import DONE, RunSpec


def _finished_run(folder: Path, spec: RunSpec) -> Path:
    run_dir = folder / spec.name
    run_dir.mkdir(parents=True)
    (run_dir / "trials.csv").write_text("trial,robot_time,mean_reward\n1,10.0,0.5\n")
    (run_dir / "config.toml").write_text(
        spec.config.to_toml(
            versions={"felis": "0.1.0", "cpu": "Some CPU", "command": "felis train --run-dir /x"}
        )
    )
    (run_dir / DONE).write_text(json.dumps({"robot_hours": None, "steps": 1000}))
    return run_dir


def test_a_kept_run_reads_back_with_its_versions_and_mean_actions(tmp_path: Path) -> None:
    spec = RunSpec(
        "replaying-bac-v5-seed3",
        Config(seed=3, env="HalfCheetah-v5", steps=1000),
        snapshot_steps=(100,),
    )
    run_dir = _finished_run(tmp_path / "sweep", spec)
    action = MeanAction(100, 1000, 12.5, 0.0125, 2, 7, 4096)
    out = tmp_path / "results"
    keep(spec, run_dir, {100: action}, out)

    assert (
        gzip.decompress((out / f"{spec.name}.csv.gz").read_bytes())
        == (run_dir / "trials.csv").read_bytes()
    )
    again = kept(spec, out)
    assert again is not None
    assert again.mean_action == {100: action}
    assert run_versions(run_dir)["command"]  # the command names the machine's folders:
    assert again.versions == {"felis": "0.1.0", "cpu": "Some CPU"}  # not kept
    record = json.loads((out / f"{spec.name}.json").read_text())
    assert record["done"] == {"robot_hours": None, "steps": 1000}
    assert record["snapshots"] == [100]


def test_a_kept_run_stands_only_for_a_run_of_its_config(tmp_path: Path) -> None:
    spec = RunSpec("replaying-bac-v5-seed3", Config(seed=3, env="HalfCheetah-v5", steps=1000))
    out = tmp_path / "results"
    keep(spec, _finished_run(tmp_path / "sweep", spec), {}, out)
    # a trial of the machinery at another scale, a changed setting: not the kept run
    for other in (
        spec.config.replace(steps=1_000_000),
        spec.config.replace(settings={"c0": 100}),
    ):
        assert kept(RunSpec(spec.name, other), out) is None
    assert kept(RunSpec("another-run", spec.config), out) is None
    assert kept(RunSpec(spec.name, spec.config, snapshot_steps=(500,)), out) is None
    # ... and a sweep with another config of the run may not write over it
    shorter = RunSpec(spec.name, spec.config.replace(steps=10))
    with pytest.raises(FelisError, match="another config.*--results-dir"):
        check_keepable(shorter, out)
    check_keepable(spec, out)  # the same run may be kept again
    check_keepable(shorter, tmp_path / "elsewhere")  # and anything where nothing is kept
    # a damaged record makes the run not made, never made with other settings
    (out / f"{spec.name}.json").write_text("{not json")
    assert kept(spec, out) is None
    (out / f"{spec.name}.json").write_text(json.dumps({"config": [1]}))
    assert kept(spec, out) is None
    keep(spec, _finished_run(tmp_path / "again", spec), {}, out)
    assert kept(spec, out) is not None
    trials = out / f"{spec.name}.csv.gz"
    trials.write_bytes(trials.read_bytes()[:20])  # truncated
    assert kept(spec, out) is None
    keep(spec, tmp_path / "again" / spec.name, {}, out)
    record = json.loads((out / f"{spec.name}.json").read_text())
    record["mean_action"] = {"100": {"steps": 100}}  # a mean action without its fields
    (out / f"{spec.name}.json").write_text(json.dumps(record))
    assert kept(spec, out) is None


def test_a_kept_run_may_be_replaced_by_the_same_run_continued(tmp_path: Path) -> None:
    config = Config(seed=1, env="HalfCheetah-v5", steps=300_000)
    spec = RunSpec("crossq-v5-seed1", config, snapshot_steps=(100_000, 300_000))
    out = tmp_path / "results"
    keep(spec, _finished_run(tmp_path / "sweep", spec), {}, out)
    every = (100_000, 300_000, 1_000_000)
    longer = RunSpec(spec.name, config.replace(steps=1_000_000), snapshot_steps=every)
    check_keepable(longer, out)  # its first 300k steps are the kept run
    assert kept(longer, out) is None  # but the kept run does not stand for it
    for not_continued in (
        RunSpec(spec.name, config.replace(steps=1_000_000), snapshot_steps=every[2:]),  # one lost
        RunSpec(spec.name, config.replace(steps=1_000_000, seed=2), snapshot_steps=every),
        RunSpec(spec.name, config.replace(steps=None, robot_hours=9.0), snapshot_steps=every),
    ):
        with pytest.raises(FelisError, match="another config"):
            check_keepable(not_continued, out)
