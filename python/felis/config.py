"""A run's configuration: what to learn, on what, for how long, with which settings.

A :class:`Config` is read from and written to TOML (``config.toml`` in every run folder; pass it
back with ``felis train --config`` to repeat the run). Every learner setting of the paper is
there, with the paper's value as its default (:func:`felis.default_settings`)::

    [run]
    algorithm = "replaying-bac"
    env = "felis/HalfCheetah-v0"
    seed = 0
    clock = "simulated"
    robot_hours = 7.0

    [settings]        # any of SETTINGS; what is left out takes the paper's value
    c0 = 100

    [env_options]     # keyword arguments of the environment's constructor
    fall_penalty = 300.0

A run folder's ``config.toml`` also has a ``[versions]`` table (felis, Python, NumPy, MuJoCo,
...), which is ignored when the file is read back.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast, get_args, get_type_hints

import numpy as np
import tomli_w

from felis import envs, presets
from felis._core import algorithms, default_settings, kernel_names, settings_schema
from felis.baselines import settings as baselines
from felis.envs.history import CommandHistory
from felis.envs.history import check_length as history_length
from felis.errors import FelisError
from felis.robot.link import RemoteRobot
from felis.robot.served import ServedRobot, is_robot, linked_address, served_task
from felis.robot.transport import RobotLinkError

if TYPE_CHECKING:
    from felis._core import AlgorithmName, Kernels
else:  # the stub's literal types; at run time they are strings, which validate() checks
    AlgorithmName = Kernels = str

__all__ = [
    "CLOCKS",
    "DEFAULT_ROBOT_HOURS",
    "SETTINGS",
    "Config",
    "all_algorithms",
    "settings_of",
    "ConfigError",
    "load_config",
    "preset_config",
    "make_environment",
    "probe_environment",
    "parse_toml",
]

#: Robot hours of a run when neither ``robot_hours`` nor ``steps`` is given: the length of the
#: paper's Replaying BAC curves (Fig. 2, middle).
DEFAULT_ROBOT_HOURS = 7.0
#: The largest seed: the learners' random generators take 64 bits.
MAX_SEED = 2**64 - 1
#: The longest budgets: a million robot hours (114 years) or 10^12 steps; past them a budget
#: is a typing slip, and its step counts would leave the numbers felis keeps exact.
MAX_ROBOT_HOURS = 1e6
MAX_STEPS = 10**12

CLOCKS = ("simulated", "real-time")
#: How the agent learns: on the loop's thread between acting (the paper's), or on a learner
#: thread of its own while ``act`` answers from the newest policy (felis.Agent.start_learning).
LEARNING = ("inline", "async")

#: Every learner setting: its meaning and whether it is a whole number, from the core's table
#: (:func:`felis._core.settings_schema`). Each algorithm has a subset of them; the defaults are
#: the paper's, from :func:`felis.default_settings`.
SETTINGS: dict[str, tuple[str, bool]] = {
    s["name"]: (f"{s['symbol']}: {s['doc']}", s["kind"] == "whole") for s in settings_schema()
}

_TABLES = ("settings", "env_options", "fit")  # the fields that are TOML tables of their own

#: Fit to the period (:mod:`felis.fitting`): the share of the control period a step leaves
#: free by default, and the keys of a config's ``[fit]`` table (what a run asks, then what the
#: fit measured and chose).
FIT_MARGIN = 0.3
FIT_ASKED = ("margin", "ratios")
FIT_RECORDED = ("period", "budget", "env_step_seconds", "measured", "chosen")
_KERNELS = tuple(kernel_names())


def _is_number(value: object) -> bool:
    # A real number of Python or NumPy, not a bool or a string that reads as one.
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


class ConfigError(FelisError):
    """A configuration that cannot run: the message names the key or file at fault."""


@dataclass
class Config:
    """Everything that defines a run (and nothing about where its files go).

    Attributes:
        algorithm: One of :func:`all_algorithms`: felis's learners (``"replaying-bac"``, ...)
            or a baseline: SB3's (``"sb3-sac"``, ``"sb3-td3"``, ``"sb3-ppo"``) or SBX's
            (``"sbx-sac"``, ``"sbx-crossq"``).
        env: A Gymnasium id: ``felis/HalfCheetah-v0`` or any Box/Box task.
        seed: Seeds the agent and the environment's first reset.
        clock: ``"simulated"`` (reproducible, as fast as possible) or ``"real-time"``.
        learning: ``"inline"`` (the loop learns between acting, until each deadline) or, in
            the real-time clock, ``"async"`` (a learner thread updates while the loop acts at
            once from the newest policy; not reproducible bit for bit).
        robot_hours: Budget in hours of robot time (:data:`DEFAULT_ROBOT_HOURS` when neither
            this nor ``steps`` is set).
        steps: Budget in control steps, instead of ``robot_hours``.
        checkpoint_minutes: Robot minutes between periodic checkpoints.
        keep_checkpoints: How many of the latest checkpoints to keep.
        diagnose_every: Trials between diagnoses of the networks in diagnostics.csv (0: never;
            :mod:`felis.diagnostics`).
        kernels: Caps the Rust kernels used (``"auto"``: the fastest the CPU runs).
        settings: Learner settings that differ from the paper's (see :data:`SETTINGS`).
        env_options: Keyword arguments of the environment's constructor.
        fit: Fit to the period (:mod:`felis.fitting`): empty for none; ``margin`` (and
            ``ratios``, the updates per step to try) to ask for one, then what it measured and
            the choice, which ``settings`` hold.
    """

    algorithm: AlgorithmName | baselines.BaselineName = "replaying-bac"
    env: str = "felis/HalfCheetah-v0"
    seed: int = 0
    clock: str = "simulated"
    learning: str = "inline"
    robot_hours: float | None = None
    steps: int | None = None
    checkpoint_minutes: float = 10.0
    keep_checkpoints: int = 3
    diagnose_every: int = 10
    kernels: Kernels = "auto"
    settings: dict[str, float] = field(default_factory=dict)
    env_options: dict[str, Any] = field(default_factory=dict)
    fit: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> Config:
        """Checks what can be checked without building the agent; returns ``self``.

        Settings are checked by :class:`felis.Agent` itself, whose messages name the setting
        and its range.
        """
        _check_algorithm(self.algorithm)
        if self.clock not in CLOCKS:
            raise ConfigError(f"clock must be one of {', '.join(CLOCKS)}, got {self.clock!r}")
        if self.learning not in LEARNING:
            raise ConfigError(
                f"learning must be one of {', '.join(LEARNING)}, got {self.learning!r}"
            )
        if is_robot(self.env) and self.clock != "real-time":
            raise ConfigError(
                f"{self.env} runs on the robot's clock, one step per period of wall-clock "
                "time: give clock = real-time (--clock real-time)"
            )
        if self.learning == "async" and self.clock != "real-time":
            raise ConfigError(
                "learning = async learns beside the robot's clock: give clock = real-time "
                "(--clock real-time); the simulated clock learns inline, reproducibly"
            )
        if self.kernels not in _KERNELS:
            raise ConfigError(f"kernels must be one of {', '.join(_KERNELS)}, got {self.kernels!r}")
        if (
            not isinstance(self.seed, int)
            or isinstance(self.seed, bool)
            or not 0 <= self.seed <= MAX_SEED
        ):
            raise ConfigError(
                f"seed must be a whole number from 0 to {MAX_SEED}, got {self.seed!r}"
            )
        if self.robot_hours is not None and self.steps is not None:
            raise ConfigError("give the budget as robot_hours or as steps, not both")
        if self.robot_hours is not None and not (
            _is_number(self.robot_hours) and 0 < self.robot_hours <= MAX_ROBOT_HOURS
        ):
            raise ConfigError(
                f"robot_hours must be a number above 0 and at most {MAX_ROBOT_HOURS:g} "
                f"(114 years), got {self.robot_hours!r}"
            )
        if self.steps is not None and (
            not isinstance(self.steps, int)
            or isinstance(self.steps, bool)
            or not 1 <= self.steps <= MAX_STEPS
        ):
            raise ConfigError(
                f"steps must be a whole number from 1 to {MAX_STEPS:.0e}, got {self.steps!r}"
            )
        if not (
            _is_number(self.checkpoint_minutes)
            and math.isfinite(self.checkpoint_minutes)
            and self.checkpoint_minutes > 0
        ):
            raise ConfigError(
                "checkpoint_minutes must be a finite number above 0, "
                f"got {self.checkpoint_minutes!r}"
            )
        if not isinstance(self.keep_checkpoints, int) or self.keep_checkpoints < 1:
            raise ConfigError(
                f"keep_checkpoints must be a whole number >= 1, got {self.keep_checkpoints!r}"
            )
        if (
            not isinstance(self.diagnose_every, int)
            or isinstance(self.diagnose_every, bool)
            or self.diagnose_every < 0
        ):
            raise ConfigError(
                f"diagnose_every must be a whole number >= 0, got {self.diagnose_every!r}"
            )
        self._validate_fit()
        if baselines.is_baseline(self.algorithm):  # SB3's and SBX's learners: their own table
            if self.clock != "simulated":
                raise ConfigError(
                    f"{self.algorithm} runs in the simulated clock only (SB3's loop has no "
                    "control deadlines): leave out clock = real-time"
                )
            problem = baselines.check_settings(self.algorithm, self.settings)
            if problem:
                raise ConfigError(problem)
            return self
        for name in self.settings:
            if name not in SETTINGS:  # the others are the core's to refuse, with its reasons
                owners = [a for a in baselines.ALGORITHMS if name in baselines.defaults(a)]
                raise ConfigError(
                    f"{name!r} is not a setting of {self.algorithm}"
                    + (f" (a setting of {', '.join(owners)})" if owners else "")
                    + f"; its settings are: {', '.join(settings_of(self.algorithm))}"
                )
        return self

    def _validate_fit(self) -> None:
        if not self.fit:
            return
        unknown = [k for k in self.fit if k not in FIT_ASKED + FIT_RECORDED]
        if unknown:
            raise ConfigError(
                f"unknown key fit.{unknown[0]} (known: {', '.join(FIT_ASKED + FIT_RECORDED)})"
            )
        if self.algorithm != "sac":
            raise ConfigError(
                f"fit to the period chooses sac's network sizes; {self.algorithm} has none to "
                "choose (the paper's learners keep the period in the real-time clock, which "
                "stops their replays at each deadline): leave out --fit-to-period / [fit]"
            )
        if is_robot(self.env):
            raise ConfigError(
                f"fit to the period measures the environment's step, which a robot ({self.env}) "
                "does not have: fit on a simulation of it, and give the sizes it chose"
            )
        margin = self.fit.get("margin", FIT_MARGIN)
        if not _is_number(margin) or not 0 <= margin < 1:
            raise ConfigError(
                f"fit.margin must be a number from 0 to below 1 (the share of the period left "
                f"free), got {margin!r}"
            )
        ratios = self.fit.get("ratios", [1])
        if (
            not isinstance(ratios, list)
            or not ratios
            or not all(
                isinstance(r, int) and not isinstance(r, bool) and 1 <= r <= 10_000 for r in ratios
            )
        ):
            raise ConfigError(
                f"fit.ratios must be a list of updates per step, whole numbers from 1 to "
                f"10000, e.g. [1, 2], got {ratios!r}"
            )
        recorded = [k for k in FIT_RECORDED if k in self.fit]
        if recorded and len(recorded) != len(FIT_RECORDED):
            missing = [k for k in FIT_RECORDED if k not in self.fit]
            raise ConfigError(
                f"fit records {', '.join(recorded)} but not {', '.join(missing)}: restore the "
                "file, or remove the fit's records to measure afresh"
            )

    def total_steps(self, control_period: float) -> int:
        """The budget in control steps, for an environment with this control period."""
        if self.steps is not None:
            return self.steps
        hours = DEFAULT_ROBOT_HOURS if self.robot_hours is None else self.robot_hours
        return max(1, int(round(hours * 3600.0 / control_period)))

    def agent_settings(self) -> dict[str, float]:
        """Keyword arguments of :class:`felis.Agent` (``lambda`` passed by that name)."""
        return dict(self.settings)

    def replace(self, **changes: Any) -> Config:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def spelt_out(self, settings: dict[str, float]) -> Config:
        """This run with nothing left to felis' defaults: every setting (``settings``, e.g.
        ``agent.settings``) and the budget, so that its config.toml means the same to a later
        felis."""
        hours = self.robot_hours
        if hours is None and self.steps is None:
            hours = DEFAULT_ROBOT_HOURS
        return self.replace(robot_hours=hours, settings=dict(settings))

    # -- TOML ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The TOML document's tables: ``run`` (every field that is set), ``settings`` and
        ``env_options``; :meth:`from_dict` reads them back to an equal Config."""
        run = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name not in _TABLES and getattr(self, f.name) is not None
        }
        tables = {
            "run": run,
            "settings": dict(self.settings),
            "env_options": dict(self.env_options),
        }
        if self.fit:
            tables["fit"] = dict(self.fit)
        return tables

    def to_toml(self, *, versions: dict[str, Any] | None = None) -> str:
        """The configuration as TOML, with a ``[versions]`` table if ``versions`` are given
        (ignored when it is read back)."""
        tables: dict[str, Any] = self.to_dict()
        if versions:
            tables["versions"] = dict(versions)
        header = (
            "# felis run configuration. Repeat the run with: felis train --config config.toml\n"
        )
        return header + tomli_w.dumps(tables)

    @classmethod
    def from_toml(cls, text: str, *, source: str = "config") -> Config:
        """Reads :meth:`to_toml`'s text (``source`` names it in errors)."""
        return cls.from_dict(parse_toml(text, source=source), source=source)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "config") -> Config:
        """Builds a Config from parsed TOML, rejecting unknown tables and keys."""
        known_tables = {"run", "settings", "env_options", "fit", "versions"}
        for table in data:
            if table not in known_tables:
                raise ConfigError(
                    f"{source}: unknown table or key {table!r} (known tables: "
                    + ", ".join(sorted(known_tables))
                    + ")"
                )
            if not isinstance(data[table], dict):
                raise ConfigError(f"{source}: {table!r} must be a table ([{table}])")
        values: dict[str, Any] = {}
        for key, value in data.get("run", {}).items():
            kind = _RUN_KEYS.get(key)
            if kind is None:
                raise ConfigError(
                    f"{source}: unknown key run.{key} (known: " + ", ".join(_RUN_KEYS) + ")"
                )
            values[key] = _typed(f"{source}: run.{key}", value, kind)
        settings: dict[str, float] = {}
        for key, value in data.get("settings", {}).items():
            if key not in SETTINGS and key not in baselines.SETTINGS:
                raise ConfigError(
                    f"{source}: unknown setting settings.{key} (settings: "
                    + ", ".join(SETTINGS)
                    + ")"
                )
            settings[key] = _typed(f"{source}: settings.{key}", value, float)
        config = cls(
            **values,
            settings=settings,
            env_options=dict(data.get("env_options", {})),
            fit=dict(data.get("fit", {})),
        )
        try:
            return config.validate()
        except ConfigError as err:
            raise ConfigError(f"{source}: {err}") from None


def all_algorithms() -> list[str]:
    """felis's learners (:func:`felis.algorithms`) and the baselines (``sb3-sac``, ...,
    ``sbx-crossq``)."""
    return [*algorithms(), *baselines.ALGORITHMS]


def settings_of(algorithm: str) -> dict[str, float]:
    """The settings ``algorithm`` takes, in its order, with their defaults: those of
    :func:`felis.default_settings` for felis's learners, the baselines' own
    (:mod:`felis.baselines.settings`) for SB3's and SBX's.

    Raises:
        ConfigError: ``algorithm`` is none of :func:`all_algorithms`.
    """
    _check_algorithm(algorithm)
    if baselines.is_baseline(algorithm):
        return baselines.defaults(algorithm)
    return default_settings(cast("AlgorithmName", algorithm))


def _check_algorithm(algorithm: str) -> None:
    if algorithm not in all_algorithms():
        raise ConfigError(
            f"unknown algorithm {algorithm!r}; choose one of " + ", ".join(all_algorithms())
        )


#: The ``[run]`` table's keys and types: every field of :class:`Config` but its tables.
_RUN_KEYS: dict[str, type] = {
    name: next(kind for kind in (str, int, float) if hint is kind or kind in get_args(hint))
    for name, hint in get_type_hints(Config).items()
    if name not in _TABLES
}


def _typed(where: str, value: Any, kind: type) -> Any:
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return value if isinstance(value, int) else float(value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be a whole number, got {value!r}")
        return value
    if not isinstance(value, str):
        raise ConfigError(f"{where} must be a string, got {value!r}")
    return value


def parse_toml(text: str, *, source: str = "config") -> dict[str, Any]:
    """Parses TOML text, turning parse errors into :class:`ConfigError`."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source} is not valid TOML: {err}") from None


def make_environment(env: str, options: dict[str, Any] | None = None) -> Any:
    """The environment ``env`` (a Gymnasium id; ``served:ID`` for that task served in a
    process of its own, :mod:`felis.robot.served`; ``robot:ADDRESS`` for a robot served there,
    :class:`~felis.robot.link.RemoteRobot`) made with the keyword arguments
    ``options``; a bad id or option raises :class:`ConfigError`. The option
    ``command_history = N`` (any environment) puts the last N commands in the state
    (:class:`~felis.envs.history.CommandHistory`)."""
    task, address = served_task(env), linked_address(env)
    options = dict(options or {})
    history = options.pop("command_history", 0)  # felis's own option, for any environment
    try:
        if history:
            history_length(history)  # before a served task's process is started
        made: Any
        if task is not None:
            made = ServedRobot(task, **options)
        elif address is not None:  # a robot served elsewhere: options are RemoteRobot's
            made = RemoteRobot(address, **options)
        else:
            made = envs.make(env, **options)
        if not history:
            return made
        try:
            return CommandHistory(made, history)
        except ValueError:
            made.close()
            raise
    except (ValueError, TypeError, RobotLinkError) as err:
        raise ConfigError(str(err).splitlines()[0]) from None
    except Exception as err:  # Gymnasium raises its own error types for bad ids and versions
        raise ConfigError(f"cannot make environment {env!r}: {err}") from None


def probe_environment(probe: Any, env: str, options: dict[str, Any]) -> None:
    """Takes one step of ``probe``, a throwaway instance of ``env`` made with ``options``, from
    a reset with the middle of the action space: options that are accepted when the environment
    is made but fail when it runs (text for a number, a NaN, a render mode whose library is
    missing) raise :class:`ConfigError` here, before a run folder is written. A served task
    (:mod:`felis.robot.served`) is not stepped: its server checked the options when it
    started, and a step of it is a tick of the robot's clock."""
    if not hasattr(probe, "step"):
        return
    shown = ", ".join(f"{k} = {v!r}" for k, v in options.items())
    try:
        with warnings.catch_warnings():  # Gymnasium's checker would warn of what is refused
            warnings.simplefilter("ignore")
            obs, _ = probe.reset(seed=0)
            space = probe.action_space
            middle = (space.low + space.high) / 2
            action = np.where(np.isfinite(middle), middle, 0).astype(space.dtype)
            next_obs, reward, *_ = probe.step(action)
        values = np.concatenate([np.ravel(obs), np.ravel(next_obs), [reward]]).astype(float)
    except Exception as err:  # the environment's own error, whatever its type
        raise ConfigError(f"{env} with {shown} fails when it runs: {err}") from None
    if not np.all(np.isfinite(values)):
        raise ConfigError(
            f"{env} with {shown} gives states or rewards that are not finite numbers: "
            "check the options' values"
        )


#: The ``[run]`` keys that every run folder's config.toml spells out (:meth:`Config.spelt_out`).
RUN_FOLDER_KEYS = ("algorithm", "env", "seed", "clock")


def load_config(path: str | Path, *, spelt_out: bool = False) -> Config:
    """Reads a Config from a TOML file (a run folder's ``config.toml`` works as it is), or from
    the preset of that name (:mod:`felis.presets`) where no such file exists.

    ``spelt_out`` (a run folder's file) requires what felis writes there: :data:`RUN_FOLDER_KEYS`,
    a budget and a ``[settings]`` table, so that an emptied file is not read as all defaults.
    """
    path = Path(path)
    if not path.exists() and str(path) in presets.names():  # a named run felis ships
        text = presets.text(str(path))
    else:
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            hint = (
                "restore it from a copy, or start the run afresh with --force"
                if spelt_out
                else f"or name a preset: {', '.join(presets.names())}"
            )
            raise ConfigError(f"cannot read config {path}: {err} ({hint})") from None
    data = parse_toml(text, source=str(path))
    if spelt_out:
        found = data.get("run")
        run: dict[str, Any] = found if isinstance(found, dict) else {}
        missing = [f"run.{k}" for k in RUN_FOLDER_KEYS if k not in run]
        if "robot_hours" not in run and "steps" not in run:
            missing.append("run.robot_hours or run.steps")
        if not data.get("settings"):
            missing.append("[settings]")
        if missing:
            raise ConfigError(
                f"{path} is incomplete (no {', '.join(missing)}): a run folder's config.toml "
                "lists the whole run; restore it from a copy, or start the run afresh with --force"
            )
    elif not data:  # an emptied or mistaken file would otherwise train the defaults for hours
        raise ConfigError(
            f"{path} sets nothing: give [run] or [settings] keys in it, or leave --config out "
            "for the defaults"
        )
    return Config.from_dict(data, source=str(path))


def preset_config(name: str) -> Config:
    """The Config of the preset `name` (:mod:`felis.presets`), whatever files lie about."""
    return Config.from_dict(parse_toml(presets.text(name), source=name), source=name)
