# Two commands: `make demo` and `make test`. Both create .venv when it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test bench paper suite clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install -q -e '.[test,sim,monitor,mc]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) tools/demo.py --config-dir configs/demo --out out/demo

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) tools/bench

paper: $(STAMP)
	$(PY) tools/paper

suite: $(STAMP)
	$(PY) tools/suite

clean:
	rm -rf out .pytest_cache build *.egg-info
