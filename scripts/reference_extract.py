"""Extract the MuJoCo suite's reference returns from a local copy of the SimbaV2 repository.

The SimbaV2 repository (https://github.com/dojeon-ai/SimbaV2) publishes, under ``results/``,
the per-seed evaluation curves of SimbaV2 and of the baselines its paper compares with. This
script reads six of those files at one commit and writes the small extract felis commits in
``docs/results/suite/reference/``: ``reference.csv`` (one row per learner, task, seed and
target step) and ``SOURCE.md`` (where each row came from). :mod:`felis.experiments.reference`
turns the extract into the table felis's docs print.

The step rule: for each run (learner, task, seed) and each target (300,000 and 1,000,000
environment steps), the row is the run's logged evaluation at the largest ``env_step`` at or
below the target. Runs log on different grids (SAC every 16,666 steps, so 299,988 and 999,960;
the others land on the targets exactly); the logged step is kept in the ``step`` column.

The files are read from the commit itself (``git show REV:path``), so uncommitted changes in a
checkout do not leak in and the commit recorded is the one the numbers came from; the path may
be a checkout or a bare repository. A copy without git (an unpacked archive) is read from its
files, and then ``--commit`` must name the commit it is a copy of.

CI has no internet and no copy of SimbaV2, so CI never runs this; the extract is committed.

    git clone https://github.com/dojeon-ai/SimbaV2 ../SimbaV2
    python scripts/reference_extract.py ../SimbaV2 [--rev COMMIT] [--out FOLDER]
"""

from __future__ import annotations

import argparse
import csv
import io
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

REPOSITORY = "https://github.com/dojeon-ai/SimbaV2"
TASKS = ("HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "Ant-v4", "Humanoid-v4")
TARGET_STEPS = (300_000, 1_000_000)
METRIC = "avg_return"
COLUMNS = ("learner", "updates_per_step", "task", "seed", "target_step", "step", "return")
DEFAULT_OUT = Path("docs/results/suite/reference")


@dataclass(frozen=True)
class Source:
    """One learner's file in the SimbaV2 repository, and the rows of it that are that learner."""

    learner: str
    updates_per_step: int
    path: str  # inside the repository
    exp_name: str  # the file's ``exp_name`` column for this learner


SOURCES = (
    Source("SAC", 1, "results/baseline/sac.csv", "sac"),
    Source("CrossQ", 1, "results/baseline/crossq.csv", "CrossQ"),
    Source("MR.Q", 1, "results/baseline/mrq.csv", "mrq"),
    Source("BRO", 10, "results/baseline/bro_utd10.csv", "bro_utd10"),
    Source("SimbaV2", 2, "results/baseline/simbaV2_utd2.csv", "simbaV2_utd2"),
    Source("SimbaV2", 8, "results/baseline/simbaV2_utd8.csv", "simbaV2_utd8"),
)


class Snapshot:
    """Files of the SimbaV2 repository at one commit: through git when the path is a
    repository (a checkout or a bare one), else from the files on disk."""

    def __init__(self, root: Path, rev: str, commit: str | None) -> None:
        self.root = root
        # Only the path's own repository: not one it happens to sit inside.
        own = (root / ".git").exists() or (
            (root / "HEAD").is_file() and (root / "objects").is_dir()
        )
        found = self._git("rev-parse", "--verify", f"{rev}^{{commit}}") if own else None
        if found is not None:
            self.commit = found.strip()
            self.via_git = True
            if commit is not None and not self.commit.startswith(commit):
                raise SystemExit(f"{root} at {rev} is {self.commit}, not {commit}")
        elif own:
            raise SystemExit(f"{root} has no commit {rev}")
        elif commit is None:
            raise SystemExit(f"{root} is not a git repository: say which commit with --commit")
        else:
            self.commit = commit
            self.via_git = False

    def _git(self, *args: str) -> str | None:
        done = subprocess.run(
            ["git", "-C", str(self.root), *args], capture_output=True, text=True, check=False
        )
        return done.stdout if done.returncode == 0 else None

    def read(self, path: str) -> str:
        """The text of `path` (relative to the repository's root) at the snapshot's commit."""
        if self.via_git:
            text = self._git("show", f"{self.commit}:{path}")
            if text is None:
                raise SystemExit(f"{path} is not in {self.root} at {self.commit}")
            return text
        return (self.root / path).read_text(encoding="utf-8")

    def blob(self, path: str) -> str | None:
        """The git object id of `path` at the snapshot's commit, when read through git."""
        if not self.via_git:
            return None
        out = self._git("rev-parse", f"{self.commit}:{path}")
        return out.strip() if out is not None else None

    def copies(self, path: str) -> list[str]:
        """The other paths under ``results/`` holding the very file `path` does (same blob)."""
        blob = self.blob(path)
        listing = self._git("ls-tree", "-r", self.commit, "results/") if blob else None
        if listing is None:
            return []
        found = (line.split("\t", 1) for line in listing.splitlines())
        return sorted(name for meta, name in found if meta.endswith(f" {blob}") and name != path)


def task_of(env_name: str) -> str:
    """The Gymnasium id of a file's ``env_name`` (one file spells ``Humanoid_v4``)."""
    return env_name.replace("_", "-")


def runs_of(source: Source, text: str) -> dict[tuple[str, int], dict[int, str]]:
    """Per (task, seed) of the suite's tasks, the logged return (as written) at each step."""
    runs: dict[tuple[str, int], dict[int, str]] = {}
    for row in csv.DictReader(io.StringIO(text)):
        task = task_of(row["env_name"])
        if task not in TASKS or row["metric"] != METRIC:
            continue
        if row["exp_name"] != source.exp_name:
            raise SystemExit(f"{source.path}: unexpected exp_name {row['exp_name']!r}")
        step = float(row["env_step"])
        if step != int(step):
            raise SystemExit(f"{source.path}: env_step {row['env_step']} is not whole")
        run = runs.setdefault((task, int(row["seed"])), {})
        if int(step) in run:
            raise SystemExit(f"{source.path}: {task} seed {row['seed']} logs step {step} twice")
        run[int(step)] = row["value"]
    return runs


def extract(source: Source, text: str) -> list[dict[str, str]]:
    """The extract's rows of one learner: per task, seed and target, the logged return at the
    largest step at or below the target."""
    runs = runs_of(source, text)
    rows = []
    for task in TASKS:
        seeds = sorted(seed for t, seed in runs if t == task)
        if not seeds:
            raise SystemExit(f"{source.path}: no {METRIC} of {task}")
        for seed in seeds:
            run = runs[(task, seed)]
            for target in TARGET_STEPS:
                below = [step for step in run if step <= target]
                if not below:
                    raise SystemExit(f"{source.path}: {task} seed {seed} logs nothing by {target}")
                step = max(below)
                rows.append(
                    {
                        "learner": source.learner,
                        "updates_per_step": str(source.updates_per_step),
                        "task": task,
                        "seed": str(seed),
                        "target_step": str(target),
                        "step": str(step),
                        "return": repr(float(run[step])),
                    }
                )
    return rows


def source_md(snapshot: Snapshot, rows: list[dict[str, str]]) -> str:
    """The extract's SOURCE.md: where each learner's rows came from and how to regenerate."""
    lines = [
        "# Reference returns: source",
        "",
        f"Extracted from {REPOSITORY} at commit `{snapshot.commit}` by",
        "`scripts/reference_extract.py` (never run in CI: it needs a copy of that repository).",
        "Regenerate with:",
        "",
        "    git clone https://github.com/dojeon-ai/SimbaV2 ../SimbaV2",
        f"    python scripts/reference_extract.py ../SimbaV2 --rev {snapshot.commit}",
        "",
        "| learner | updates per step | file | git blob | same file also at | seeds per task "
        "| steps logged |",
        "|---|---|---|---|---|---|---|",
    ]
    for source in SOURCES:
        mine = [
            r
            for r in rows
            if r["learner"] == source.learner
            and r["updates_per_step"] == str(source.updates_per_step)
        ]
        seeds = {(r["task"], r["seed"]) for r in mine}
        per_task = sorted({sum(1 for t, _ in seeds if t == task) for task in TASKS})
        steps = sorted({int(r["step"]) for r in mine})
        blob = snapshot.blob(source.path)
        copies = ", ".join(f"`{c}`" for c in snapshot.copies(source.path)) or "-"
        lines.append(
            f"| {source.learner} | {source.updates_per_step} | `{source.path}` | "
            f"{f'`{blob[:12]}`' if blob else '-'} | {copies} | "
            f"{', '.join(map(str, per_task))} | {', '.join(f'{s:,}' for s in steps)} |"
        )
    lines += [
        "",
        f"Tasks: {', '.join(TASKS)} (the files' `env_name`; SimbaV2 (8)'s file writes",
        f"`_v4` for `-v4`). The value is the files' `{METRIC}` metric.",
        "",
        "Step rule: per run (learner, task, seed) and target step (300,000 and 1,000,000",
        "environment steps), the evaluation logged at the largest `env_step` at or below the",
        "target; `target_step` is the target, `step` the logged step (SAC logs every 16,666",
        "steps, so 299,988 and 999,960; the others log at the targets). `return` is the logged",
        "value as a float.",
        "",
        "Gymnasium (as of the commit above): the runs are on the MuJoCo `-v4` environments.",
        "SimbaV2's own files were committed (2025-02-17, `8ede698`) while the repository",
        "pinned `gymnasium==1.0.0a2` (`deps/requirements.txt`, with `mujoco==3.1.6`); since",
        "2025-02-21 it has pinned Gymnasium at git commit",
        "`d92e030e9a0b03806deda51122c705169313f158` (2025-02-09, between 1.0.0 and 1.1.0).",
        "The baselines' files record no Gymnasium version: SAC's were committed 2025-03-24",
        "(`358d724`, under the later pin); CrossQ's, MR.Q's and BRO's come from their authors'",
        "code, and the repository does not say which Gymnasium that used.",
        "",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Reads the SimbaV2 copy the command line names and writes the extract."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("simbav2", type=Path, help="a checkout or bare clone of SimbaV2")
    parser.add_argument("--rev", default="HEAD", help="the commit to read (default HEAD)")
    parser.add_argument("--commit", help="the commit a copy without git is of")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"default {DEFAULT_OUT}")
    args = parser.parse_args(argv)

    snapshot = Snapshot(args.simbav2, args.rev, args.commit)
    rows = [row for source in SOURCES for row in extract(source, snapshot.read(source.path))]
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "reference.csv").open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    (args.out / "SOURCE.md").write_text(source_md(snapshot, rows), encoding="utf-8")
    print(f"{len(rows)} rows from {snapshot.commit} to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
