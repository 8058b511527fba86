"""docs/guide/your-robot.md names the wheels that `make wheel` builds, and the Python they serve."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def robot_install_section() -> str:
    text = (ROOT / "docs" / "guide" / "your-robot.md").read_text(encoding="utf-8")
    return text.split("## Install on a robot computer", 1)[1].split("\n#", 1)[0]


def test_the_documented_wheels_are_the_built_ones() -> None:
    version = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"][
        "version"
    ]
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    assert "--compatibility manylinux2014" in makefile, "the tag the docs name"
    (targets,) = re.findall(r"^WHEEL_TARGETS \?= (.+)$", makefile, flags=re.M)
    arches = [target.split("-")[0] for target in targets.split()]
    assert arches == ["x86_64", "aarch64"]
    built = {f"felis-{version}-cp311-abi3-manylinux2014_{a}.manylinux_2_17_{a}.whl" for a in arches}
    assert set(re.findall(r"felis-[\w.-]+?\.whl", robot_install_section())) == built


def test_the_documented_python_is_the_abi3_minimum() -> None:
    bindings = (ROOT / "crates" / "felis-py" / "Cargo.toml").read_text(encoding="utf-8")
    (minor,) = re.findall(r'"abi3-py3(\d+)"', bindings)
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert pyproject["project"]["requires-python"] == f">=3.{minor}"
    assert f"CPython 3.{minor} or newer" in robot_install_section()
