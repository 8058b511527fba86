# The README's commands. `make train` runs the main job, `make test` every test.
PYTHON ?= python3
export MUJOCO_GL ?= egl

.PHONY: install train figures test test-rust test-python test-aarch64 lint docs bench wheel check-wheel

install:
	$(PYTHON) -m pip install -q -e '.[test,tensorboard]'

# Replaying BAC on felis/HalfCheetah-v0 with the paper's settings, 7 robot hours (12 to 24 minutes
# on one core, by the README's machines); the run folder is runs/replaying-bac-HalfCheetah-v0-seed0.
train: install
	$(PYTHON) -m felis.cli train

# The README's pictures: 2 robot hours of Replaying BAC (about 5 minutes), its learning curve
# and a filmstrip of its mean action.
FIGURES_RUN ?= runs/readme-replaying-bac-2h
figures: install
	$(PYTHON) -m felis.cli train --robot-hours 2 --run-dir $(FIGURES_RUN) --force --progress lines
	$(PYTHON) -m felis.cli plot $(FIGURES_RUN) --x robot-hours -o docs/results/learning-curve.png \
	  --title "Replaying BAC on felis/HalfCheetah-v0, seed 0 (each point averages 100 trials)"
	$(PYTHON) -m felis.cli render $(FIGURES_RUN) --no-video --filmstrip docs/results/filmstrip.png \
	  --start 2 --seconds 0.6 --poses 8 --spread 0.8

test: install test-rust test-python

test-rust:
	cargo test -p felis-core --release

test-python:
	$(PYTHON) -m pytest -q

# felis-core's tests built for aarch64 (the portable kernels an ARM CPU runs) and run under
# QEMU's user mode. The SAC Pendulum learning test is skipped there: emulated, its few seconds
# of training take many minutes (its products are checked by the other tests at every level).
# Needs Debian's qemu-user, gcc-aarch64-linux-gnu and libc6-dev-arm64-cross, and
# `rustup target add aarch64-unknown-linux-gnu`.
test-aarch64:
	CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc \
	CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L /usr/aarch64-linux-gnu" \
	  cargo test -p felis-core --release --target aarch64-unknown-linux-gnu -- --skip sac::pendulum

# Style (and the links of the Rust docs), then types: mypy over the package and the tests
# (pyproject.toml's [tool.mypy]), and _core.pyi against the compiled module.
lint: install
	cargo fmt --all --check
	cargo clippy --workspace --release --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps
	$(PYTHON) -m ruff check python tests benchmarks scripts
	$(PYTHON) -m ruff format --check python tests benchmarks scripts
	$(PYTHON) -m mypy
	$(PYTHON) -m mypy.stubtest felis._core --allowlist stubtest-allowlist.txt

# The documentation site, into site/: broken links, missing pages and API names that do not
# resolve fail the build (mkdocs.yml). It reads felis's own tables, so felis is installed first.
docs:
	$(PYTHON) -m pip install -q -e '.[docs]'
	NO_MKDOCS_2_WARNING=1 $(PYTHON) -m mkdocs build --strict

bench: install
	cargo bench -p felis-core
	$(PYTHON) benchmarks/bench_core.py
	$(PYTHON) benchmarks/bench_env.py
	$(PYTHON) -m felis.cli bench

wheel:
	$(PYTHON) -m maturin build --release -o dist

# The wheel installs and runs in a fresh virtual environment with no Rust toolchain on PATH.
check-wheel: wheel
	rm -rf /tmp/felis-wheel-venv && $(PYTHON) -m venv /tmp/felis-wheel-venv
	/tmp/felis-wheel-venv/bin/pip install -q dist/felis-*.whl
	cd /tmp && env PATH=/tmp/felis-wheel-venv/bin:/usr/bin:/bin /tmp/felis-wheel-venv/bin/python -c \
	  "import felis, numpy as np; from felis import presets; assert presets.names(), 'no presets in the wheel'; a = felis.Agent('replaying-bac', 31, 6); a.act(np.zeros(31)); print('wheel ok:', felis.__version__, a.kernels, presets.names())"
