"""Stable-Baselines3's SAC, TD3 and PPO as felis runs: ``sb3-sac``, ``sb3-td3``, ``sb3-ppo``.

Why the same ``felis train --algorithm sb3-sac`` and not a command of its own: a baseline is
compared with felis's learners run for run, so it takes the same budget, seed, environment and
checkpoint options and writes the same run folder (config.toml, trials.csv, checkpoints/,
tensorboard/), which ``felis plot``, ``felis evaluate``, ``felis render``, ``felis.resume`` and
the paper's analysis then read unchanged. What differs is small and kept here: the SB3
hyperparameters (:mod:`felis.baselines.settings`, a Python table: felis's own settings table in
the Rust core holds felis's learners only), the session that drives ``model.learn``
(:mod:`felis.baselines.training`), the checkpoint files (:mod:`felis.baselines.store`) and the
policy that evaluate and render run (:mod:`felis.baselines.policy`).

torch and SB3 are imported only when such a run is trained or loaded; without the extra (``pip
install 'felis[baselines]'``) that is a one-line error and the rest of felis works as before.
"""
