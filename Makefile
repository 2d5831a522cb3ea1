# Two commands: `make demo` and `make test`. Both create .venv when it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast chromium bench paper suite safety-case clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install -q -e '.[test,sim,monitor,mc]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) tools/demo.py --config-dir configs/demo --out out/demo

# The real-time tests mostly wait on real time (flights at 1x): four side by side keep the whole
# suite under 10 minutes on 2 cores. `make test-fast` is the unit and property part (< 1 min).
TEST_WORKERS ?= 4
test: $(STAMP) chromium
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist worksteal

# The monitor page's test drives a real headless Chromium (Debian's package): installed here,
# before the tests run side by side, rather than by a test under pytest's per-test timeout.
# Where it cannot be installed (no root, no apt-get) that test says why and is skipped.
chromium: $(STAMP)
	@$(PY) -c 'from apfd.monitor import headless; print("chromium:", headless.ensure_chromium())' || true

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

bench: $(STAMP)
	$(PY) tools/bench

paper: $(STAMP)
	$(PY) tools/paper

suite: $(STAMP)
	$(PY) tools/suite

# The Monte Carlo safety case (docs/safety-case.md): tools/safety_case's default of 25 000 encounters (about 20 900 cooperative: 0 LoS in them bounds P(LoS) below 1.5e-4) x off,paper,safe, resumable.
safety-case: $(STAMP)
	$(PY) tools/safety_case

clean:
	rm -rf out .pytest_cache build *.egg-info
