# taps-gym: one entry point for set-up, the main job, tests and benchmarks.
# Everything installs from the package registries by name into .venv.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
TAPS   := $(VENV)/bin/taps

.PHONY: setup demo test test-rust test-py test-all lint stubs docs bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip

# Builds the Rust extension in release mode and installs the package editable.
setup: $(PY)
	$(PIP) install -e '.[test]'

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

bench: setup
	$(PY) benchmarks/throughput.py

clean:
	rm -rf $(VENV) target results
