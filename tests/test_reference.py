"""The MuJoCo suite's reference table, from the committed extract of SimbaV2's published results.

The figures checked here are the ones the suite's docs quote beside felis's own results: SAC,
CrossQ, MR.Q, BRO and SimbaV2 on Gymnasium's MuJoCo v4 tasks, the mean over seeds of the return
at 300,000 / 1,000,000 environment steps. :data:`QUOTED` is that table as the docs print it
(written down from the published claim, not from felis's code); the test recomputes cells from
the extract's rows with the csv module alone and checks every cell of
:func:`felis.experiments.reference.load_reference` against the quoted figure, within rounding.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from felis.errors import FelisError
from felis.experiments.reference import (
    Learner,
    caption,
    load_reference,
    reference_markdown,
)

ROOT = Path(__file__).resolve().parent.parent
EXTRACT = ROOT / "docs" / "results" / "suite" / "reference" / "reference.csv"
TASKS = ("HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "Ant-v4", "Humanoid-v4")

# learner, updates per step, seeds: per task, (return at 300k, return at 1M)
QUOTED: dict[tuple[str, int, int], tuple[tuple[int, int], ...]] = {
    ("SAC", 1, 10): ((8593, 11321), (2160, 2787), (2470, 4536), (3532, 5734), (3015, 4826)),
    ("CrossQ", 1, 10): ((10012, 12893), (2644, 2467), (5941, 6257), (5712, 6980), (9039, 10480)),
    ("MR.Q", 1, 10): ((10835, 12940), (2469, 2693), (4509, 6040), (4674, 6902), (4997, 10224)),
    ("BRO", 10, 5): ((10391, 15420), (1250, 1802), (1051, 3036), (5314, 7467), (1728, 5681)),
    ("SimbaV2", 2, 10): ((9892, 12022), (3502, 4054), (5499, 6938), (6200, 7429), (7012, 10546)),
    ("SimbaV2", 8, 5): ((9286, 11593), (3795, 4151), (4200, 6164), (5992, 6941), (9531, 11704)),
}


def rows_of(learner: str, updates: int, task: str, target: int) -> list[dict[str, str]]:
    with EXTRACT.open(newline="", encoding="utf-8") as f:
        return [
            r
            for r in csv.DictReader(f)
            if (r["learner"], r["updates_per_step"], r["task"], r["target_step"])
            == (learner, str(updates), task, str(target))
        ]


def test_the_table_is_six_learners_by_five_tasks_with_their_seeds() -> None:
    table = load_reference(EXTRACT)
    assert table.learners == tuple(Learner(name, u) for name, u, _ in QUOTED)
    assert table.tasks == TASKS
    assert table.steps == (300_000, 1_000_000)
    assert len(table.cells) == 6 * 5 * 2
    for name, updates, seeds in QUOTED:
        assert table.seed_counts(Learner(name, updates)) == {seeds}, name


@pytest.mark.parametrize(
    ("learner", "updates", "task", "target"),
    [
        ("CrossQ", 1, "Hopper-v4", 300_000),
        ("SAC", 1, "Humanoid-v4", 1_000_000),
        ("BRO", 10, "Walker2d-v4", 300_000),
        ("SimbaV2", 8, "Ant-v4", 1_000_000),
    ],
)
def test_a_cell_is_the_mean_of_its_seeds_rows(
    learner: str, updates: int, task: str, target: int
) -> None:
    rows = rows_of(learner, updates, task, target)
    seeds = {r["seed"] for r in rows}
    assert len(seeds) == len(rows) > 0
    assert all(int(r["step"]) <= target for r in rows)
    mean = sum(float(r["return"]) for r in rows) / len(rows)
    cell = load_reference(EXTRACT).cell(Learner(learner, updates), task, target)
    assert cell.seeds == len(rows)
    assert cell.mean == pytest.approx(mean, rel=1e-12)


def test_every_cell_is_the_figure_the_docs_quote() -> None:
    table = load_reference(EXTRACT)
    for (name, updates, _), per_task in QUOTED.items():
        for task, figures in zip(TASKS, per_task, strict=True):
            for step, quoted in zip(table.steps, figures, strict=True):
                mean = table.cell(Learner(name, updates), task, step).mean
                assert abs(mean - quoted) <= 0.5, (name, updates, task, step, mean, quoted)


def test_the_markdown_states_seed_counts_other_than_ten() -> None:
    text = reference_markdown(load_reference(EXTRACT))
    lines = text.splitlines()
    assert len(lines) == 2 + 6
    assert lines[0] == "| learner (updates per step) | " + " | ".join(TASKS) + " |"
    assert lines[2].startswith("| SAC (1) | 8,593 / 11,321 | 2,160 / 2,787 |")
    labels = [line.split(" | ")[0].removeprefix("| ") for line in lines[2:]]
    assert labels == [
        "SAC (1)",
        "CrossQ (1)",
        "MR.Q (1)",
        "BRO (10, 5 seeds)",
        "SimbaV2 (2)",
        "SimbaV2 (8, 5 seeds)",
    ]
    assert "300,000 / 1,000,000" in caption(load_reference(EXTRACT))


def test_an_uneven_seed_count_is_stated_in_its_cell(tmp_path: Path) -> None:
    with EXTRACT.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    # CrossQ's Hopper at 1M loses a seed: that cell, and no other of CrossQ's row, says so.
    gone = next(
        i
        for i, r in enumerate(rows)
        if (r["learner"], r["task"], r["target_step"]) == ("CrossQ", "Hopper-v4", "1000000")
    )
    del rows[gone]
    path = tmp_path / "reference.csv"
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    line = next(x for x in reference_markdown(load_reference(path)).splitlines() if "CrossQ" in x)
    assert line.startswith("| CrossQ (1) | ")
    assert line.count("seeds") == 1
    assert line.split(" | ")[2].endswith(" (9 seeds)"), "the Hopper cell, at 1M"


def test_an_incomplete_or_doubled_extract_is_an_error(tmp_path: Path) -> None:
    text = EXTRACT.read_text(encoding="utf-8").splitlines(keepends=True)
    header, body = text[0], text[1:]
    no_humanoid = tmp_path / "a.csv"
    no_humanoid.write_text(
        header + "".join(r for r in body if "Humanoid" not in r or "BRO" not in r)
    )
    with pytest.raises(FelisError, match="no BRO \\(10\\) Humanoid-v4"):
        load_reference(no_humanoid)
    doubled = tmp_path / "b.csv"
    doubled.write_text(header + "".join(body) + body[0])
    with pytest.raises(FelisError, match="twice"):
        load_reference(doubled)
    no_column = tmp_path / "c.csv"
    no_column.write_text(header.replace("target_step", "target") + "".join(body))
    with pytest.raises(FelisError, match="no column target_step"):
        load_reference(no_column)
