# The README's commands. `make train` runs the main job, `make test` every test.
PYTHON ?= python3
export MUJOCO_GL ?= egl

.PHONY: install train figures test test-rust test-python test-aarch64 lint docs bench wheel \
  check-manylinux check-wheel check-wheel-no-avx check-wheel-aarch64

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

# The release wheels: one for x86-64 and one for aarch64 (Raspberry Pi 4 and 5, Jetson), each
# manylinux2014 (glibc 2.17 or newer) and abi3 (CPython 3.11 or newer). zig (the ziglang package)
# links both against glibc 2.17's symbols, so that this machine builds both with no manylinux
# container; linked by the system's gcc and Debian's aarch64 cross gcc, the same wheels needed
# glibc 2.34 (auditwheel: manylinux_2_34), which leaves out Ubuntu 20.04 (Jetson's JetPack 5) and
# Raspberry Pi OS 11. Neither build sets a target CPU: the x86-64 wheel chooses its AVX2 or
# AVX-512 kernels at run time (check-wheel-no-avx), the aarch64 one uses only the NEON that every
# armv8-a CPU has (check-wheel-aarch64). Needs `pip install ziglang auditwheel` (.ci/run's
# versions) and `rustup target add aarch64-unknown-linux-gnu`; WHEEL_TARGETS=x86_64-unknown-linux-gnu
# builds the x86-64 wheel alone.
WHEEL_TARGETS ?= x86_64-unknown-linux-gnu aarch64-unknown-linux-gnu
wheel:
	rm -f dist/felis-*.whl
	for target in $(WHEEL_TARGETS); do \
	  $(PYTHON) -m maturin build --release -o dist --zig --compatibility manylinux2014 \
	    --target $$target || exit 1; \
	done

# auditwheel finds each wheel's libraries and symbols within manylinux2014's.
check-manylinux: wheel
	@for target in $(WHEEL_TARGETS); do \
	  tag=manylinux_2_17_$${target%%-*}; whl=$$(ls dist/felis-*.$$tag.whl) || exit 1; \
	  $(PYTHON) -m auditwheel show $$whl | tr -s ' \n' ' ' | grep -q "platform tag: \"$$tag\"" \
	    || { $(PYTHON) -m auditwheel show $$whl; exit 1; }; \
	  echo "auditwheel: $$whl is $$tag"; \
	done

# The x86-64 wheel installs and runs in a fresh virtual environment with no Rust toolchain on PATH.
WHEEL_VENV = /tmp/felis-wheel-venv
check-wheel: wheel
	rm -rf $(WHEEL_VENV) && $(PYTHON) -m venv $(WHEEL_VENV)
	$(WHEEL_VENV)/bin/pip install -q dist/felis-*_x86_64.whl
	env -u PYTHONPATH PATH=$(WHEEL_VENV)/bin:/usr/bin:/bin $(WHEEL_VENV)/bin/python \
	  scripts/check_wheel.py --machine x86_64

# The same on an emulated CPU without AVX (QEMU's Nehalem): felis falls back to its SSE2 kernels.
# numpy's OpenBLAS, left to detect the CPU under QEMU, runs instructions the Nehalem lacks;
# OPENBLAS_CORETYPE names its kernels. Needs qemu-user.
check-wheel-no-avx: check-wheel
	env -u PYTHONPATH OPENBLAS_CORETYPE=Nehalem qemu-x86_64 -cpu Nehalem $(WHEEL_VENV)/bin/python \
	  scripts/check_wheel.py --machine x86_64 --kernels sse2

# The aarch64 wheel on an emulated Raspberry Pi 4 (QEMU's Cortex-A72, armv8-a): Debian's arm64
# Python with the wheel and its dependencies from PyPI (scripts/aarch64-python.sh; AARCH64_ROOT
# is kept to reuse its downloads). Needs qemu-user.
AARCH64_ROOT ?= build/aarch64
check-wheel-aarch64: wheel
	scripts/aarch64-python.sh $(AARCH64_ROOT) $$(ls dist/felis-*_aarch64.whl)
	env -u PYTHONPATH qemu-aarch64 -cpu cortex-a72 -L $(AARCH64_ROOT)/sysroot \
	  $(AARCH64_ROOT)/sysroot/usr/bin/python3 scripts/check_wheel.py --machine aarch64 --kernels neon
