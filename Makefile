# The README's commands. `make train` runs the main job, `make test` every test.
PYTHON ?= python3
export MUJOCO_GL ?= egl

.PHONY: install train test test-rust test-python lint bench wheel check-wheel

install:
	$(PYTHON) -m pip install -q -e '.[test]'

train: install
	$(PYTHON) -m felis.demo

test: install test-rust test-python

test-rust:
	cargo test -p felis-core --release

test-python:
	$(PYTHON) -m pytest -q

lint: install
	cargo fmt --all --check
	cargo clippy --workspace --release --all-targets -- -D warnings
	$(PYTHON) -m ruff check python tests benchmarks
	$(PYTHON) -m ruff format --check python tests benchmarks

bench: install
	cargo bench -p felis-core
	$(PYTHON) benchmarks/bench_core.py
	$(PYTHON) benchmarks/bench_env.py

wheel:
	$(PYTHON) -m maturin build --release -o dist

# The wheel installs and runs in a fresh virtual environment with no Rust toolchain on PATH.
check-wheel: wheel
	rm -rf /tmp/felis-wheel-venv && $(PYTHON) -m venv /tmp/felis-wheel-venv
	/tmp/felis-wheel-venv/bin/pip install -q dist/felis-*.whl
	cd /tmp && env PATH=/tmp/felis-wheel-venv/bin:/usr/bin:/bin /tmp/felis-wheel-venv/bin/python -c \
	  "import felis, numpy as np; a = felis.Agent('replaying-bac', 31, 6); a.act(np.zeros(31)); print('wheel ok:', felis.__version__, a.kernels)"
