"""What fit to the period measures on this machine for each task of the MuJoCo suite.

For each task, the fit of ``felis train --config crossq --fit-to-period --fit-ratios 1,2``
(:mod:`felis.fitting`): each network of its ladder, the seconds of one update and of one whole
control step (environment, act and observe, the updates), that step as a share of the task's
control period (the ratio that decides: at most 1 - margin), and the network the fit chose.
The suite's sizes (``felis.experiments.suite.SIZES``) are this benchmark's choices on the
machine of its runs, measured beside one other run.

    python benchmarks/bench_fit.py [--margin 0.3] [--tasks Hopper-v5,Ant-v5]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402

from common import machine  # noqa: E402

from felis.config import FIT_MARGIN, preset_config  # noqa: E402
from felis.experiments import suite  # noqa: E402
from felis.fitting import fit_to_period  # noqa: E402
from felis.training import make_env  # noqa: E402


def fit_of(env_id: str, margin: float) -> dict[str, object]:
    """The fit's record for `env_id`, each candidate's step as a share of the period."""
    config = preset_config("crossq").replace(env=env_id, fit={"margin": margin, "ratios": [1, 2]})
    env = make_env(config.validate())
    try:
        fit = fit_to_period(config, env).fit
    finally:
        env.close()
    for row in fit["measured"]:
        row["share_of_period"] = round(row["step_seconds"] / fit["period"], 4)
    return {"task": env_id, **fit}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--margin", type=float, default=FIT_MARGIN)
    parser.add_argument("--tasks", default=",".join(suite.TASKS))
    args = parser.parse_args()
    fits = [fit_of(task, args.margin) for task in args.tasks.split(",")]
    print(json.dumps({"benchmark": "fit to the period", "machine": machine(), "fits": fits}))


if __name__ == "__main__":
    main()
