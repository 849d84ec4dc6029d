# taps-gym: one entry point for set-up, the main job, tests and benchmarks.
# Everything installs from the package registries by name into .venv.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
TAPS   := $(VENV)/bin/taps

.PHONY: setup wheel wheel-smoke demo test test-rust test-py test-all lint stubs docs bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip

# The local editable build targets x86-64-v3 (AVX2/FMA) when this CPU has AVX2; the wheel
# (`make wheel`, what we ship) is built for baseline x86-64. Results are bit-identical.
LOCAL_RUSTFLAGS ?= $(shell grep -qw avx2 /proc/cpuinfo 2>/dev/null && echo -C target-cpu=x86-64-v3)

# Builds the Rust extension in release mode and installs the package editable, with every extra
# the tests need (the core alone is `pip install taps-gym`).
setup: $(PY)
	rm -f py/taps_gym/_core.cpython-*.so  # an old per-version build would shadow the abi3 one
	RUSTFLAGS="$(LOCAL_RUSTFLAGS)" $(PIP) install -e '.[test,rl,deploy]'

# The shipped wheel in dist/: abi3, baseline x86-64, with an x86-64-v3 build inside that the
# package takes at import on a CPU with AVX2/FMA (scripts/wheel.py; own cargo target folders).
wheel: setup
	$(PY) scripts/wheel.py --out dist

# The main job.
demo: setup
	$(TAPS) leaderboard --suite paper --agents all --seeds 5 --out results

test-rust:
	cargo test --workspace --exclude taps-py

test-py: setup
	$(VENV)/bin/pytest

test: setup test-rust test-py

# Everything, including the Ray tests against a local Ray instance.
test-all: test
	$(PIP) install -e '.[test,ray]'
	$(VENV)/bin/pytest -m ray

# The option tables of _core.pyi and docs/model.md are generated from the Rust SimSpec.
stubs docs: setup
	$(PY) -m taps_gym.schema

lint: setup
	$(PY) -m taps_gym.schema --check
	$(PY) -m mypy.stubtest taps_gym._core --allowlist .stubtest-allowlist
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# Builds the wheel, installs it in a fresh venv (core, then the rl extra) and runs it from a
# temp folder outside the checkout (part of .ci/run).
wheel-smoke: setup
	tests/wheel_smoke.sh

bench: setup
	$(PY) benchmarks/throughput.py

clean:
	rm -rf $(VENV) target results dist
