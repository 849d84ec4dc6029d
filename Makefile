# taps-gym: one entry point for set-up, the main job, tests and benchmarks.
# Everything installs from the package registries by name into .venv.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
TAPS   := $(VENV)/bin/taps

.PHONY: setup wheel wheel-smoke demo test test-rust test-explore test-py test-all lint stubs docs bench check-page clean

UV     := $(VENV)/bin/uv

# uv (from PyPI) installs the dependencies: from its cache it links files instead of unpacking
# them again, which made torch's CUDA wheels a minute of every fresh venv. pip stays in the venv.
$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip

$(UV): $(PY)
	$(PIP) install -q uv

# The local editable build targets x86-64-v3 (AVX2/FMA) when this CPU has AVX2; the wheel
# (`make wheel`, what we ship) is built for baseline x86-64. Results are bit-identical.
LOCAL_RUSTFLAGS ?= $(shell grep -qw avx2 /proc/cpuinfo 2>/dev/null && echo -C target-cpu=x86-64-v3)

# Builds the Rust extension in release mode and installs the package editable, with every extra
# the tests need (the core alone is `pip install taps-gym`).
setup: $(UV)
	rm -f py/taps_gym/_core.cpython-*.so  # an old per-version build would shadow the abi3 one
	# --reinstall-package: uv would otherwise reuse its cached build of the package whatever changed
	# in the Rust sources; cargo decides what to rebuild.
	RUSTFLAGS="$(LOCAL_RUSTFLAGS)" $(UV) pip install --python $(PY) --reinstall-package taps-gym -e '.[test,rl,deploy]'

# The shipped wheel in dist/: abi3, baseline x86-64, with an x86-64-v3 build inside that the
# package takes at import on a CPU with AVX2/FMA (scripts/wheel.py; own cargo target folders).
wheel: setup
	$(PY) scripts/wheel.py --out dist

# The main job.
demo: setup
	$(TAPS) leaderboard --suite paper --agents all --seeds 5 --out results

# The property tests draw from a fixed seed, so the gate passes or fails on the code, not on
# the draw; cases that once failed are replayed first from the *.proptest-regressions files.
# `make test-explore` draws new cases (a fresh seed each run) to look for what the fixed draw misses.
PROPTEST_RNG_SEED ?= 20261224
test-rust:
	PROPTEST_RNG_SEED=$(PROPTEST_RNG_SEED) cargo test --workspace --exclude taps-py

test-explore: setup
	env -u PROPTEST_RNG_SEED cargo test --workspace --exclude taps-py
	HYPOTHESIS_PROFILE=explore $(VENV)/bin/pytest

test-py: setup
	$(VENV)/bin/pytest

test: setup test-rust test-py

# Everything, including the Ray tests against a local Ray instance.
test-all: test
	$(UV) pip install --python $(PY) -e '.[test,ray]'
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

# Renders the leaderboard page (default: the one `make demo` writes) in headless Chromium to a PNG
# for a person to look at. Chromium comes from Debian: apt-get install chromium-headless-shell.
PAGE ?= results/index.html
SHOT ?= results/page.png
check-page:
	@test -f $(PAGE) || { echo "check-page: $(PAGE) does not exist (run make demo first)"; exit 1; }
	@BROWSER=$$(command -v chromium-headless-shell || command -v chromium || command -v /usr/lib/chromium/chromium-headless-shell || true); \
	if [ -z "$$BROWSER" ] && [ -x /usr/lib/chromium/headless_shell ]; then BROWSER=/usr/lib/chromium/headless_shell; fi; \
	if [ -z "$$BROWSER" ]; then echo "check-page: skipped, no Chromium (apt-get install chromium-headless-shell)"; exit 0; fi; \
	"$$BROWSER" --headless --no-sandbox --disable-gpu --hide-scrollbars --window-size=1280,6000 \
		--screenshot=$(abspath $(SHOT)) file://$(abspath $(PAGE)) 2>/dev/null && echo "check-page: wrote $(SHOT)"

bench: setup
	$(PY) benchmarks/throughput.py

clean:
	rm -rf $(VENV) target results dist
