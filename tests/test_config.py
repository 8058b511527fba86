"""A Config survives its TOML: parse(dump(c)) == c for every field, nested tables included."""

from __future__ import annotations

import dataclasses
import tomllib
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from felis import algorithms, presets
from felis.config import (
    CLOCKS,
    LEARNING,
    MAX_ROBOT_HOURS,
    MAX_SEED,
    MAX_STEPS,
    SETTINGS,
    Config,
    ConfigError,
)
from felis.errors import FelisError

_INT64 = st.integers(-(2**63), 2**63 - 1)
_POSITIVE = st.floats(min_value=1e-9, max_value=1e12, allow_nan=False)
_TEXT = st.text(st.characters(exclude_categories=["Cs"]), max_size=20)
# Any TOML value an environment's keyword argument can take: tables and arrays nest.
_TOML_SCALAR = st.one_of(st.booleans(), _INT64, st.floats(allow_nan=False), _TEXT)
_TOML_VALUE = st.recursive(
    _TOML_SCALAR,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_TEXT, inner, max_size=4),
    max_leaves=12,
)


@st.composite
def _budget(draw: st.DrawFn) -> tuple[float | None, int | None]:
    # robot hours, or steps, or neither (the default): never both
    return draw(
        st.one_of(
            st.just((None, None)),
            st.tuples(st.floats(min_value=1e-9, max_value=MAX_ROBOT_HOURS), st.none()),
            st.tuples(st.none(), st.integers(1, MAX_STEPS)),
        )
    )


#: A value for every field of Config. A field added to Config must be added here too
#: (test_every_field_is_generated), and then the round trip proves that it is serialised.
FIELDS = {
    "algorithm": st.sampled_from(algorithms()),
    "env": _TEXT,
    "seed": st.integers(0, MAX_SEED),
    "clock": st.sampled_from(CLOCKS),
    "learning": st.sampled_from(LEARNING),  # async in the real-time clock: configs() sees to it
    "checkpoint_minutes": _POSITIVE,
    "keep_checkpoints": st.integers(1, 2**63 - 1),
    "diagnose_every": st.integers(0, 2**63 - 1),
    "kernels": st.sampled_from(["auto", "baseline"]),
    "settings": st.dictionaries(
        st.sampled_from(sorted(SETTINGS)),
        st.one_of(_INT64, st.floats(allow_nan=False)),
    ),
    "env_options": st.dictionaries(_TEXT, _TOML_VALUE, max_size=5),
    # a fit asked for (sac's alone: configs() makes such a config sac's)
    "fit": st.one_of(
        st.just({}),
        st.fixed_dictionaries(
            {"margin": st.floats(0, 0.99)},
            optional={"ratios": st.lists(st.integers(1, 10_000), min_size=1, max_size=3)},
        ),
    ),
}
_BUDGET_FIELDS = ("robot_hours", "steps")


@st.composite
def configs(draw: st.DrawFn) -> Config:
    values: dict[str, Any] = {name: draw(strategy) for name, strategy in FIELDS.items()}
    values.update(zip(_BUDGET_FIELDS, draw(_budget()), strict=True))
    if values["fit"]:
        values["algorithm"] = "sac"
    if values["learning"] == "async":
        values["clock"] = "real-time"
    return Config(**values)


def test_every_field_is_generated() -> None:
    fields = {f.name for f in dataclasses.fields(Config)}
    generated = set(FIELDS) | set(_BUDGET_FIELDS)
    assert generated == fields, (
        f"Config fields without a generator here: {sorted(fields - generated)}; make sure "
        "Config.to_dict and Config.from_dict carry them, then add them to FIELDS"
    )


@settings(max_examples=100, deadline=None)
@given(configs())
def test_every_config_round_trips_through_toml(config: Config) -> None:
    text = config.to_toml(versions={"felis": "0.0.0", "date": "2026-01-01"})
    assert Config.from_toml(text) == config
    # and the file is plain TOML that other tools read
    assert tomllib.loads(text)["run"]["algorithm"] == config.algorithm


def test_a_field_without_serialisation_fails_the_round_trip() -> None:
    # What the property test catches: a field that to_dict writes and from_dict does not know.
    @dataclasses.dataclass
    class Grown(Config):
        replay_ratio: float = 1.0

    with pytest.raises(ConfigError, match="unknown key run.replay_ratio"):
        Grown.from_toml(Grown(replay_ratio=2.0).to_toml())


def test_spelt_out_makes_the_budget_and_every_setting_explicit() -> None:
    full = {"c0": 30, "rho": 0.5}
    config = Config(settings={"c0": 30}).spelt_out(full)
    assert (config.robot_hours, config.steps, config.settings) == (7.0, None, full)
    assert Config(steps=5).spelt_out(full).robot_hours is None
    assert Config(robot_hours=0.5).spelt_out({}).robot_hours == 0.5


def test_a_preset_is_read_by_name_and_options_beside_it_override_it(
    tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gymnasium

    from felis import cli, presets
    from felis.config import load_config
    from felis.training import make_agent

    assert "droq" in presets.names() and presets.describe("droq").startswith("DroQ")
    monkeypatch.chdir(tmp_path)
    droq = load_config("droq")
    assert droq.algorithm == "sac"
    assert droq.settings["updates_per_step"] == 20 and droq.settings["layer_norm"] == 1
    # Its settings are sac's and in range: they build an agent.
    agent = make_agent(droq, gymnasium.make("Pendulum-v1"))
    assert agent.settings["dropout"] == 0.01
    args = cli.build_parser().parse_args(["train", "--config", "droq", "--seed", "3"])
    config = cli.train._config_from(args)
    assert (config.seed, config.settings) == (3, droq.settings)
    # A file of that name, where there is one, is what is read.
    (tmp_path / "droq").write_text('[run]\nalgorithm = "bac"\n', encoding="utf-8")
    assert load_config("droq").algorithm == "bac"


@pytest.mark.parametrize("name", presets.names())
def test_every_preset_says_what_it_is_and_builds_its_agent(name: str) -> None:
    import gymnasium

    from felis.config import load_config
    from felis.training import make_agent

    lines = presets.text(name).splitlines()
    assert lines[0].startswith("# ") and lines[1].startswith("# From ")
    config = load_config(name)
    agent = make_agent(config, gymnasium.make("Pendulum-v1"))
    assert all(agent.settings[key] == value for key, value in config.settings.items())


def test_the_crossq_preset_is_crossqs_settings_of_sac() -> None:
    from felis.config import load_config

    crossq = load_config("crossq")
    assert crossq.algorithm == "sac"
    expect = dict(batch_norm=1, adam_beta1=0.5, actor_every=3, critic_hidden=1024)
    assert {k: crossq.settings[k] for k in expect} == expect
    assert all(crossq.settings[k] == 1e-3 for k in ("actor_lr", "critic_lr", "alpha_lr"))


def test_crossq_small_is_the_crossq_preset_at_smaller_sizes() -> None:
    from felis.config import load_config, preset_config

    crossq, small = load_config("crossq"), preset_config("crossq-small")
    sizes = dict(actor_hidden=128, critic_hidden=128, batch_size=128)
    assert small.settings == {**crossq.settings, **sizes}


def test_a_name_that_is_neither_a_file_nor_a_preset_lists_the_presets(tmp_path: Any) -> None:
    from felis import presets
    from felis.config import load_config

    listed = "crossq, crossq-small, droq, replaying-bac-stable"
    with pytest.raises(ConfigError, match=rf"cannot read config .*nosuch.*name a preset: {listed}"):
        load_config(tmp_path / "nosuch")
    presets_listed = rf"no preset 'nosuch'; the presets are: {listed}"
    with pytest.raises(FelisError, match=presets_listed):
        presets.text("nosuch")
