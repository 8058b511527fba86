"""The documentation site's build hooks (mkdocs.yml names this file): page text that is made,
not typed, so that it is told in one place.

A page asks for it with a marker line, an HTML comment that a Markdown viewer shows as nothing:

- ``<!-- settings: ALGORITHM -->``: ALGORITHM's settings, each with its symbol, default, valid
  values and meaning, from the core's own table (``felis.algorithm_schema()`` names a learner's
  settings, ``felis.settings_schema()`` describes each one), which is what ``felis.Agent``,
  ``felis train`` and the config files check against.
- ``<!-- presets: ALGORITHM -->``: the presets of ALGORITHM that ship with felis
  (``felis.presets``), each with its first comment line and the settings it sets.
- ``<!-- summary: FOLDER: ARGUMENTS -->``: the command ``felis summary ARGUMENTS`` run in
  ``docs/FOLDER`` on committed per-trial CSVs (pilots that no experiment's report tabulates),
  shown as the command and the tables it prints.
- ``<!-- results: EXPERIMENT -->``: ``docs/results/EXPERIMENT/results.md`` as the experiment's
  report wrote it (``felis reproduce EXPERIMENT``), under the page's own heading: its title
  dropped, its headings one level down, its links made relative to the page, and its
  ``Figure: NAME.png.`` lines shown as the figures.

An experiment whose report has not been committed yet gets a page of its own at
``results/EXPERIMENT/results.md`` saying so, so that links to it hold until it is.
"""

from __future__ import annotations

import posixpath
import re
import shlex
import tomllib
from pathlib import Path
from typing import Any

import felis
from felis import presets
from felis.baselines import settings as baselines
from felis.cli import build_parser
from felis.summary import summary_table

# The experiments of `felis reproduce`, each writing docs/results/NAME/results.md.
EXPERIMENTS = ("paper", "baselines", "stability", "suite", "robot")

MARKER = re.compile(r"^<!-- (settings|presets|results|summary): (.+?) -->$", re.M)
FIGURES = re.compile(r"^Figures?: (.+)\.$", re.M)
HEADING = re.compile(r"^(#+) ", re.M)
LINK = re.compile(r"(!?\[[^\]]*\]\()([^)\s]+)\)")


def number(value: float, kind: str) -> str:
    """A default as the command line would take it: whole numbers without a point."""
    return str(int(value)) if kind == "whole" else f"{value:g}"


def settings_table(algorithm: str) -> str:
    """ALGORITHM's settings as a Markdown table, in the core's order."""
    schema = {row["name"]: row for row in felis.settings_schema()}
    (entry,) = [a for a in felis.algorithm_schema() if a["name"] == algorithm]
    learner = entry["name"]  # the registry's own name, typed as one
    lines = [
        "| setting | symbol | default | valid values | what it is |",
        "|---|---|---|---|---|",
    ]
    for name in entry["settings"]:
        row = schema[name]
        default = number(row["defaults"][learner], row["kind"])
        cells = [f"`{name}`", row["symbol"], default, row["rule"], row["doc"]]
        lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")
    return "\n".join(lines)


def baselines_table() -> str:
    """Every baseline's settings as one Markdown table, a column of defaults per baseline."""
    names = list(baselines.ALGORITHMS)
    lines = [
        "| setting | what it is | " + " | ".join(f"`{n}`" for n in names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    defaults = {name: baselines.defaults(name) for name in names}
    for setting, (meaning, whole) in baselines.SETTINGS.items():
        kind = "whole" if whole else "real"
        cells = [
            number(defaults[n][setting], kind) if setting in defaults[n] else "" for n in names
        ]
        lines.append(f"| `{setting}` | {meaning} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def presets_table(algorithm: str) -> str:
    """The presets whose run is ALGORITHM, with what each says it is and the settings it sets."""
    lines = ["| preset | what it is | its settings |", "|---|---|---|"]
    for name in presets.names():
        preset = tomllib.loads(presets.text(name))
        if preset["run"]["algorithm"] != algorithm:
            continue
        settings = ", ".join(f"`{k} = {v}`" for k, v in preset.get("settings", {}).items())
        lines.append(f"| `{name}` | {presets.describe(name)} | {settings} |")
    if len(lines) == 2:
        return f"No preset ships for `{algorithm}`."
    return "\n".join(lines)


def summary_text(marker: str, docs_dir: Path) -> str:
    """The command of a ``summary`` marker and what it prints, read in its folder."""
    folder, arguments = (part.strip() for part in marker.split(":", 1))
    args = build_parser().parse_args(["summary", *shlex.split(arguments)])
    sources = [docs_dir / folder / source for source in args.sources]
    tables = summary_table(sources, args.level, args.window, args.at, args.diagnostics, args.span)
    command = f"```sh\ncd docs/{folder}\nfelis summary {arguments}\n```"
    return f"{command}\n\n{tables}"


def results_text(experiment: str, page_dir: str, docs_dir: Path) -> str:
    """EXPERIMENT's results.md, fitted into a page in the folder ``page_dir`` of ``docs_dir``."""
    folder = f"results/{experiment}"
    source = docs_dir / folder / "results.md"
    if not source.exists():
        return (
            f"The report of this experiment is not committed yet: `felis reproduce {experiment}`"
            " writes it when its runs are made."
        )
    prefix = posixpath.relpath(folder, page_dir or ".")
    text = source.read_text(encoding="utf-8")
    text = re.sub(r"\A# .*\n+", "", text)  # the page has its own title
    text = HEADING.sub(lambda m: "#" + m.group(1) + " ", text)

    def relink(match: re.Match[str]) -> str:
        target = match.group(2)
        if re.match(r"[a-z]+:|#|/", target):
            return match.group(0)
        return f"{match.group(1)}{prefix}/{target})"

    def figures(match: re.Match[str]) -> str:
        names = [n.strip() for n in match.group(1).split(",")]
        if not all(n.endswith(".png") for n in names):
            return match.group(0)  # "Figure: none yet."
        return "\n\n".join(f"![{n}]({prefix}/{n})" for n in names)

    return FIGURES.sub(figures, LINK.sub(relink, text))


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    docs_dir = Path(config["docs_dir"])
    page_dir = posixpath.dirname(page.file.src_uri)

    def expand(match: re.Match[str]) -> str:
        kind, name = match.groups()
        if kind == "settings":
            return baselines_table() if name == "baselines" else settings_table(name)
        if kind == "presets":
            return presets_table(name)
        if kind == "summary":
            return summary_text(name, docs_dir)
        return results_text(name, page_dir, docs_dir)

    return MARKER.sub(expand, markdown)


def on_files(files: Any, config: Any) -> Any:
    from mkdocs.structure.files import File

    docs_dir = Path(config["docs_dir"])
    for experiment in EXPERIMENTS:
        uri = f"results/{experiment}/results.md"
        if not (docs_dir / uri).exists():
            note = results_text(experiment, f"results/{experiment}", docs_dir)
            files.append(File.generated(config, uri, content=f"# {experiment}\n\n{note}\n"))
    return files
