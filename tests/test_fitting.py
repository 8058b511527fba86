"""Fit to the period (felis.fitting): the largest network and update ratio whose measured step
fits the period, written into config.toml and never measured again for that run."""

from __future__ import annotations

from pathlib import Path

import pytest

from felis import fitting
from felis.checkpoint import load_agent
from felis.cli import main
from felis.config import Config, ConfigError, load_config, preset_config
from felis.fitting import LADDER, fit_to_period
from felis.training import make_env

ENV = "Pendulum-v1"  # a 50 ms period
#: Fake update seconds of each network of the ladder, smallest first.
COSTS = (0.001, 0.003, 0.006, 0.012, 0.040, 0.160)


def _crossq(**fit: object) -> Config:
    return preset_config("crossq-small").replace(env=ENV, steps=40, fit=dict(fit)).validate()


@pytest.fixture
def fake_costs(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Replaces the measurements by :data:`COSTS` (an env step of 0.5 ms, act and observe
    0.1 ms); returns the critic widths measured, in order."""
    measured: list[int] = []

    def agent_seconds(config: Config, dims: tuple[int, int], settings: dict) -> tuple:
        index = next(i for i, s in enumerate(LADDER) if s.settings().items() <= settings.items())
        measured.append(int(settings["critic_hidden"]))
        return 0.0001, COSTS[index]

    monkeypatch.setattr(fitting, "_agent_seconds", agent_seconds)
    monkeypatch.setattr(fitting, "_env_step_seconds", lambda env, seed: 0.0005)
    return measured


def test_the_largest_network_then_the_most_updates_that_fit_are_chosen(fake_costs) -> None:
    config = _crossq(margin=0.3, ratios=[1, 2])
    fitted = fit_to_period(config, make_env(config))
    # budget 35 ms; steps 0.6 ms + ratio x cost: 12 ms at 2 updates is 24.6 ms, 40 ms never fits
    chosen = LADDER[3]
    assert {k: fitted.settings[k] for k in chosen.settings()} == chosen.settings()
    assert fitted.settings["updates_per_step"] == 2
    fit = fitted.fit
    assert fit["period"] == pytest.approx(0.05) and fit["budget"] == pytest.approx(0.035)
    assert [(r["critic_hidden"], r["updates_per_step"], r["fits"]) for r in fit["measured"]] == [
        (128, 1, True),
        (128, 2, True),
        (256, 1, True),
        (256, 2, True),
        (256, 1, True),
        (256, 2, True),
        (512, 1, True),
        (512, 2, True),
        (1024, 1, False),
    ]
    assert fake_costs == [128, 256, 256, 512, 1024]  # the 2048 network is never built
    assert fit["measured"][7]["step_seconds"] == pytest.approx(0.0246)
    assert "critics 512 wide, batch 256, 2 updates per step" in fit["chosen"]
    assert "24.60 ms per step measured, of 35.00 ms" in fitting.describe(fit)
    # the other settings are the preset's, and a fitted config is returned as it is
    assert fitted.settings["batch_norm"] == 1 and fitted.settings["actor_every"] == 3
    assert fit_to_period(fitted, make_env(config)) is fitted
    assert len(fake_costs) == 5
    # written and read back: the same run
    assert Config.from_toml(fitted.to_toml()) == fitted


def test_a_wider_margin_chooses_less_and_none_that_fits_is_an_error(fake_costs) -> None:
    config = _crossq(margin=0.85)  # 7.5 ms: one update of the 6 ms network is 6.6 ms
    fitted = fit_to_period(config, make_env(config))
    assert fitted.settings["critic_hidden"] == 256 and fitted.settings["batch_size"] == 256
    assert fitted.settings["updates_per_step"] == 1  # the run's own ratio
    with pytest.raises(ConfigError, match=r"even the smallest network .* 1\.60 ms per step"):
        fit_to_period(_crossq(margin=0.99), make_env(config))


@pytest.mark.parametrize(
    ("fit", "algorithm", "message"),
    [
        ({"margin": 1.0}, "sac", "fit.margin must be a number from 0 to below 1"),
        ({"margin": "big"}, "sac", "fit.margin must be a number"),
        ({"ratios": [0]}, "sac", "fit.ratios must be a list of updates per step"),
        ({"ratios": 2}, "sac", "fit.ratios must be a list"),
        ({"width": 2}, "sac", "unknown key fit.width"),
        ({"margin": 0.3, "chosen": "x"}, "sac", "fit records chosen but not period"),
        ({"margin": 0.3}, "replaying-bac", "the paper's learners keep the period"),
    ],
)
def test_bad_fits_are_refused_before_a_run(fit: dict, algorithm: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        Config(env=ENV, fit=fit).replace(algorithm=algorithm).validate()


def test_a_robot_is_not_fitted_it_has_no_step_to_measure() -> None:
    for env in ("served:Pendulum-v1", "robot:tcp://127.0.0.1:5755"):
        config = _crossq(margin=0.3).replace(env=env, clock="real-time")
        with pytest.raises(ConfigError, match="does not have: fit on a simulation"):
            config.validate()


def test_a_fitted_run_repeats_from_its_config_without_measuring(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    run = tmp_path / "fitted"
    # measured for real, on this machine: the choice is whatever fits here
    code = main(
        ["train", "--config", "crossq-small", "--env", ENV, "--steps", "40", "--run-dir", str(run)]
        + ["--fit-to-period", "0.3", "--fit-ratios", "1,2", "--progress", "lines"]
    )
    assert code == 0
    written = load_config(run / "config.toml", spelt_out=True)
    fit = written.fit
    assert fit["margin"] == 0.3 and fit["ratios"] == [1, 2] and fit["measured"][0]["fits"]
    chosen = next(r for r in fit["measured"] if fitting._label(r) == fit["chosen"])
    for key in ("actor_hidden", "critic_hidden", "batch_size", "updates_per_step"):
        assert written.settings[key] == chosen[key]
    (checkpoint,) = (run / "checkpoints").glob("*.ckpt")
    agent, _ = load_agent(checkpoint)
    assert agent.settings["critic_hidden"] == chosen["critic_hidden"]
    assert "fit to the period: actor" in capsys.readouterr().out

    def never(*args: object) -> None:
        raise AssertionError("a fitted run was measured again")

    monkeypatch.setattr(fitting, "_agent_seconds", never)
    again = tmp_path / "again"
    assert main(["train", "--config", str(run / "config.toml"), "--run-dir", str(again)]) == 0
    assert load_config(again / "config.toml", spelt_out=True) == written
    assert main(["train", "--resume", str(run), "--steps", "400"]) == 0
