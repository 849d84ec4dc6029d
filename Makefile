# taps-gym: one entry point for set-up, the main job, tests and benchmarks.
# Everything installs from the package registries by name into .venv.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
TAPS   := $(VENV)/bin/taps

.PHONY: setup demo test test-rust test-py test-all lint bench check-page clean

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

lint: setup
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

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
	rm -rf $(VENV) target results
