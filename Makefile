# The README's two commands are `make demo` and `make test`; both create .venv/ if missing,
# and install the Debian packages they need through apt-get when missing (.ci/system-packages;
# where that cannot be done, they stop before anything else with one line naming them).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# Debian packages: python3-venv for the virtual environment; for the tests, chromium (the
# HTML report in a headless browser, tests/test_browser.py) and ffmpeg (the MP4 animation).
SYSTEM_PACKAGES := python3-venv
TEST_SYSTEM_PACKAGES := chromium ffmpeg

.PHONY: install install-dev demo test test-system-packages lint docs bench example-rl clean

$(BIN)/python:
	@PYTHON=$(PYTHON) sh .ci/system-packages $(SYSTEM_PACKAGES)
	$(PYTHON) -m venv $(VENV)

# Stamps make a second run reuse .venv/; they are redone when pyproject.toml changes.
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet --disable-pip-version-check -e .
	touch $@

# The tests exercise every optional part (Dask, pandas, the benchmark's peers), so the test
# environment has them all: nothing is skipped for want of a package.
$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[dev,bench]'
	touch $@ $(VENV)/.installed $(VENV)/.installed-bench

$(VENV)/.installed-bench: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[bench]'
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed

install-dev: $(VENV)/.installed-dev

demo: install
	$(BIN)/illusion reproduce --out out/paper

test-system-packages:
	@PYTHON=$(PYTHON) sh .ci/system-packages $(TEST_SYSTEM_PACKAGES)

# Two workers (pytest-xdist): the suite's figures and subprocesses keep both cores busy.
test: test-system-packages install-dev
	$(BIN)/python -m pytest -q -n 2

lint: install-dev
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

# The documentation site (docs/: Markdown pages through MyST, the API reference from the
# docstrings), built as the test suite builds it: every warning an error, every reference
# checked. Open out/docs/index.html.
docs: install-dev
	$(BIN)/python -m sphinx -E -W --keep-going -n -q -b html -d out/docs/.doctrees docs out/docs

# The speed benchmark (README, Performance): installs the peers of the bench extra. Its
# harness is benchmarks/ at the repository's root (not in the wheel), run from here.
bench: $(VENV)/.installed-bench
	$(BIN)/python -m benchmarks --out out/bench

# The training example (examples/train_gym.py, docs: the Gymnasium page): installs the rl
# extra (Stable-Baselines3 and torch, about 2.9 GB of wheels with torch's CUDA libraries)
# into .venv, trains PPO on paper-mpc and compares it with the scenario's own producer.
$(VENV)/.installed-rl: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[rl]'
	touch $@ $(VENV)/.installed

example-rl: $(VENV)/.installed-rl
	$(BIN)/python examples/train_gym.py --out out/example-rl/result.json

clean:
	rm -rf out .pytest_cache
