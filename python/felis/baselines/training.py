"""A run of a baseline in felis's run folder: SB3's or SBX's ``learn`` with felis's logs and
checkpoints.

One session serves both libraries: SBX's learners are SB3's algorithm classes with JAX
networks, so they take the same constructor arguments, run the same ``learn`` loop with SB3's
callbacks and save and load the same way; the library is chosen by the run's algorithm
(:func:`felis.baselines.libraries.learners`). SB3 drives its own loop (``model.learn``); a
callback sees each step's reward and ``info``,
writes a :class:`felis.trials.Trial` row to trials.csv and TensorBoard as each trial ends, and
writes a checkpoint (:mod:`felis.baselines.store`) at the first trial end after each
``checkpoint_minutes`` of robot time, at each step of ``checkpoint_at`` (mid-trial: to keep the
agent at given steps), and one when the budget is spent or SIGINT/SIGTERM stops the run. The
columns of trials.csv that have no meaning for SB3 are NaN (``mean_k``, ``capped_share``,
``mean_abs_d``) or 0 (``deadline_misses``: SB3 runs in the simulated clock only); ``replays`` is
the gradient updates done during the trial (SAC and TD3: critic updates; PPO: minibatch
updates).

A resume continues the run from the newest checkpoint: its step, trial and update counts, its
replay buffer and its trials.csv (cut to the checkpoint's trials). It is not bit for bit the run
that never stopped: SB3 saves no random generator states (torch's, NumPy's, the environment's),
and the environment starts a new trial; a checkpoint taken mid-trial (at the budget's end or on
a signal) leaves that trial's steps counted but without a row of trials.csv.
"""

from __future__ import annotations

import io
import math
import signal
import threading
import time
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any

import numpy as np

from felis.baselines import libraries
from felis.baselines.libraries import check_installed, learners, sb3, use_threads
from felis.baselines.policy import Sb3Policy, load_model
from felis.baselines.settings import FIXED, defaults, library
from felis.baselines.store import Sb3Checkpoint, Sb3Store
from felis.config import Config, ConfigError, make_environment, parse_toml
from felis.envs.robot import control_period
from felis.logs import RunLogs
from felis.runs import RunFolder, check_new_budget, check_starting_over, versions
from felis.trials import SPEED_KEYS, Trial

__all__ = ["resume_baseline", "train_baseline"]


def _model(config: Config, env: Any) -> Any:
    """A new model of ``config`` (every hyperparameter from its settings and FIXED)."""
    lib = learners(config.algorithm)
    s = config.settings
    whole = {k: int(v) for k, v in s.items()}
    common: dict[str, Any] = dict(
        learning_rate=s["learning_rate"],
        batch_size=whole["batch_size"],
        gamma=s["gamma"],
        seed=config.seed,
        device="cpu",
        verbose=0,
    )
    if config.algorithm == "sb3-ppo":
        import torch  # its activation function

        return lib.PPO(
            FIXED["sb3-ppo"]["policy"],
            env,
            n_steps=whole["n_steps"],
            n_epochs=whole["n_epochs"],
            gae_lambda=s["gae_lambda"],
            clip_range=s["clip_range"],
            ent_coef=s["ent_coef"],
            vf_coef=s["vf_coef"],
            max_grad_norm=s["max_grad_norm"],
            policy_kwargs=dict(
                log_std_init=s["log_std_init"],
                ortho_init=False,
                activation_fn=torch.nn.ReLU,
                net_arch=dict(pi=[256, 256], vf=[256, 256]),
            ),
            **common,
        )
    replay = dict(
        buffer_size=whole["buffer_size"],
        learning_starts=whole["learning_starts"],
        train_freq=whole["train_freq"],
        gradient_steps=whole["gradient_steps"],
        **common,
    )
    if config.algorithm == "sbx-crossq":  # no target networks: no tau
        widths = dict(pi=[whole["actor_hidden"]] * 2, qf=[whole["critic_hidden"]] * 2)
        return lib.CrossQ(
            "MlpPolicy",
            env,
            ent_coef="auto",
            policy_delay=whole["policy_delay"],
            policy_kwargs=dict(net_arch=widths),
            **replay,
        )
    off_policy = dict(
        tau=s["tau"],
        policy_kwargs=dict(net_arch=list(FIXED[config.algorithm]["net_arch"])),
        **replay,
    )
    if config.algorithm in ("sb3-sac", "sbx-sac"):
        return lib.SAC("MlpPolicy", env, ent_coef="auto", **off_policy)
    act_dim = env.action_space.shape[0]
    noise = sb3().common.noise.NormalActionNoise(
        np.zeros(act_dim), s["action_noise_std"] * np.ones(act_dim)
    )
    return lib.TD3(
        "MlpPolicy",
        env,
        action_noise=noise,
        policy_delay=whole["policy_delay"],
        target_policy_noise=s["target_policy_noise"],
        target_noise_clip=s["target_noise_clip"],
        **off_policy,
    )


def _updates(model: Any) -> int:
    """Gradient updates so far: SB3's ``_n_updates`` counts PPO's epochs, not its minibatches."""
    n = int(getattr(model, "_n_updates", 0))
    if hasattr(model, "n_epochs"):
        return n * math.ceil(model.n_steps / model.batch_size)
    return n


def _versions(algorithm: str) -> dict[str, Any]:
    own = {k: v for k, v in versions().items() if k != "kernels"}  # felis's Rust kernels: unused
    return {**own, **libraries.versions(algorithm)}


class _Session:
    """One process's share of a baseline's run (see the module's docstring)."""

    def __init__(
        self,
        config: Config,
        env: Any,
        folder: RunFolder | None,
        *,
        resumed: tuple[Sb3Checkpoint, Any] | None,
        on_trial_end: Callable[[Trial], bool | None] | None,
        on_checkpoint: Callable[[Path], None] | None,
        checkpoint_at: Collection[int] = (),
        progress: str,
        tensorboard: bool | str,
        handle_signals: bool,
    ) -> None:
        use_threads(config)
        self.checkpoint_at = frozenset(checkpoint_at)
        self.config, self.folder = config, folder
        self.env = env  # made by the caller, which may need its control period first
        self.dt = control_period(env)
        self.total = config.total_steps(self.dt)
        self.every = max(1, int(round(config.checkpoint_minutes * 60.0 / self.dt)))
        counters = resumed[0].counters if resumed else {}
        if resumed is None:
            self.model = _model(config, self.env)
        else:
            self.model = resumed[1]  # loaded without an environment: it gets this one
            self.model.set_env(self.env)  # and starts a new trial: learn() resets it
        self.off_policy = hasattr(self.model, "replay_buffer")
        self.trials_done = int(counters.get("trials", 0))
        self.start_wall = float(counters.get("wall_time", 0.0))
        self.on_trial_end, self.on_checkpoint = on_trial_end, on_checkpoint
        self.handle_signals = handle_signals
        self.store: Sb3Store | None = None
        if folder is not None:
            self.store = Sb3Store(folder.path / "checkpoints", keep=config.keep_checkpoints)
        self.logs = RunLogs(
            folder,
            total_steps=self.total,
            dt=self.dt,
            progress=progress,
            tensorboard=tensorboard,
            resumed_trials=self.trials_done if resumed else None,
            start_steps=self.model.num_timesteps,
            diagnostics=False,  # SB3's learners have none
        )
        self.trials: list[Trial] = []
        self.stopped = "budget"
        self.last_checkpoint: Path | None = None

    def steps(self) -> int:
        return int(self.model.num_timesteps)

    def save(self, wall_time: float) -> None:
        if self.store is None:
            return
        self.logs.sync()
        model = io.BytesIO()
        self.model.save(model)
        buffer = None
        if self.off_policy:
            data = io.BytesIO()
            self.model.save_replay_buffer(data)
            buffer = data.getvalue()
        counters = {
            "algorithm": self.config.algorithm,
            "env_id": self.config.env,
            "config": self.config.to_toml(),
            "steps": self.steps(),
            "trials": self.trials_done,
            "wall_time": wall_time,
            "updates": _updates(self.model),
            "buffer_size": int(self.model.replay_buffer.size()) if buffer is not None else 0,
        }
        self.last_checkpoint = self.store.save(Sb3Checkpoint(counters, model.getvalue(), buffer))
        if self.on_checkpoint is not None:
            self.on_checkpoint(self.last_checkpoint)

    def run(self) -> dict[str, Any]:
        lib = sb3()
        session = self
        steps0, updates0, t0 = self.steps(), _updates(self.model), time.perf_counter()

        def wall() -> float:
            return self.start_wall + time.perf_counter() - t0

        class Trials(lib.common.callbacks.BaseCallback):  # type: ignore[name-defined]
            """Sums each trial's rewards, speeds and reward terms; ends trials and saves."""

            def _on_training_start(self) -> None:
                self.rewards: list[float] = []
                self.rows: list[tuple[float, ...]] = []
                self.keys: tuple[str, ...] | None = None
                self.updates_at_start = _updates(session.model)
                self.next_save = (session.steps() // session.every + 1) * session.every
                self.save_due = False

            def _on_step(self) -> bool:
                info, done = self.locals["infos"][0], bool(self.locals["dones"][0])
                if self.keys is None:
                    terms = tuple(k for k in info if k.startswith("reward_"))
                    speed = next((k for k in SPEED_KEYS if k in info), None)
                    self.keys, self.speed = terms, speed
                self.rewards.append(float(self.locals["rewards"][0]))
                row = [float(info[k]) for k in self.keys]
                if self.speed:
                    row.append(float(info[self.speed]))  # the last column
                self.rows.append(tuple(row))
                if done:
                    self._end_trial()
                steps = session.steps()
                periodic = done and steps >= self.next_save
                if (periodic or steps in session.checkpoint_at) and steps < session.total:
                    self.save_due = True
                    if not session.off_policy:  # PPO's rollout is not saved: now
                        self._on_rollout_end()
                return session.stopped == "budget"

            def _on_rollout_end(self) -> None:
                # SAC and TD3 store a step's transition after this callback's _on_step: their
                # checkpoint waits for the end of the rollout, when the buffer holds it.
                if self.save_due:
                    self.save_due = False
                    session.save(wall())
                    self.next_save = (session.steps() // session.every + 1) * session.every

            def _end_trial(self) -> None:
                n = len(self.rewards)
                columns = list(zip(*self.rows, strict=True))
                keys = self.keys or ()
                updates = _updates(session.model)
                session.trials_done += 1
                trial = Trial(
                    trial=session.trials_done,
                    robot_time=session.steps() * session.dt,
                    steps=n,
                    mean_reward=sum(self.rewards) / n,
                    mean_speed=sum(columns[-1]) / n if self.speed else math.nan,
                    replays=updates - self.updates_at_start,
                    mean_k=math.nan,
                    capped_share=math.nan,
                    mean_abs_d=math.nan,
                    wall_time=wall(),
                    terms={k: sum(c) / n for k, c in zip(keys, columns, strict=False)},
                )
                self.updates_at_start = updates
                self.rewards, self.rows = [], []
                session.record(trial)

        previous: dict[signal.Signals, Any] = {}
        if self.handle_signals and threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                previous[signum] = signal.signal(signum, self._signal)
        try:
            remaining = self.total - steps0
            if remaining > 0:
                self.model.learn(
                    total_timesteps=remaining,
                    reset_num_timesteps=steps0 == 0,
                    callback=Trials(),
                    progress_bar=False,
                )
            self.save(wall())
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
            self.logs.close()
        session_steps, session_wall = self.steps() - steps0, wall() - self.start_wall
        return dict(
            agent=Sb3Policy(self.model, self.config, self.trials_done),
            trials=self.trials,
            run_dir=self.folder.path if self.folder else None,
            steps=self.steps(),
            robot_time=self.steps() * self.dt,
            wall_time=wall(),
            stopped=self.stopped,
            checkpoint=self.last_checkpoint,
            replays=_updates(self.model) - updates0,
            clock="simulated",
            session_steps=session_steps,
            session_robot_time=session_steps * self.dt,
            session_wall_time=session_wall,
            env=self.env,
        )

    def record(self, trial: Trial) -> None:
        self.trials.append(trial)
        self.logs.record(trial)
        if self.on_trial_end is not None and self.on_trial_end(trial) is False:
            self.stopped = "callback"

    def _signal(self, signum: int, frame: Any) -> None:
        self.stopped = signal.Signals(signum).name
        signal.signal(signum, signal.SIG_DFL)


def _spelt_out(config: Config) -> Config:
    return config.spelt_out({**defaults(config.algorithm), **config.settings})


def train_baseline(
    config: Config,
    *,
    run_dir: str | Path | None,
    force: bool,
    **session: Any,
) -> dict[str, Any]:
    """Trains a baseline, SB3's or SBX's (:func:`felis.train`'s arguments); the fields of a
    :class:`felis.TrainResult`."""
    config = _spelt_out(config)
    check_installed(config.algorithm)
    folder = None
    if run_dir is not None:
        folder = RunFolder.create(run_dir, force=force)
        fixed = {k: str(v) for k, v in FIXED[config.algorithm].items()}
        table = f"{library(config.algorithm)}_fixed"  # sb3_fixed or sbx_fixed
        folder.write_config(config.to_toml(versions={**_versions(config.algorithm), table: fixed}))
    env = make_environment(config.env, config.env_options)
    return _Session(config, env, folder, resumed=None, **session).run()


def resume_baseline(folder: RunFolder, config: Config, *, new_budget: bool, **session: Any):
    """Continues a baseline's run from its newest intact checkpoint (:func:`felis.resume`)."""
    store = Sb3Store(folder.path / "checkpoints")
    if not store.paths():
        check_starting_over(folder, stacklevel=3)
        return train_baseline(config, run_dir=folder.path, force=True, **session)
    folder.remove_leftovers(stacklevel=3)  # of writes that a crash cut short
    check_installed(config.algorithm)
    use_threads(config)

    def use(path: Path, checkpoint: Sb3Checkpoint) -> Any:
        own = Config.from_toml(checkpoint.counters["config"], source=f"{path} (config)")
        if (own.algorithm, own.env, own.seed, own.settings) != (
            config.algorithm,
            config.env,
            config.seed,
            config.settings,
        ):
            raise ConfigError(
                f"{path} is not a checkpoint of this run (its algorithm, environment, seed or "
                f"settings differ from {folder.config_path}); restore config.toml if it was "
                "edited"
            )
        return load_model(config.algorithm, checkpoint, path)  # a damaged one: the one before

    path, checkpoint, model = store.load_newest(use)
    env = make_environment(config.env, config.env_options)
    if new_budget:  # before the session rolls the logs back to the checkpoint
        total = config.total_steps(control_period(env))
        try:
            check_new_budget(folder.path, int(checkpoint.counters["steps"]), total)
        except ConfigError:
            env.close()
            raise
    run = _Session(config, env, folder, resumed=(checkpoint, model), **session)
    if new_budget:
        text = folder.config_path.read_text(encoding="utf-8")
        recorded = parse_toml(text, source=str(folder.config_path)).get("versions")
        folder.write_config(config.to_toml(versions=recorded))
    return run.run()
