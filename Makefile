# Two entry points for a fresh machine (see README "Quickstart"):
#   make demo   create .venv, install vpp4dc + the OpenCV plugin, run `vpp4dc demo`
#   make test   create .venv, install the dev extras, run the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PIP := $(BIN)/python -m pip

.PHONY: demo test install bench lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml plugins/vpp4dc-opencv/pyproject.toml
	$(PIP) install --quiet -e ".[demo,testing]" -e plugins/vpp4dc-opencv
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/vpp4dc demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_projector.py

lint: $(STAMP)
	$(PIP) install --quiet ruff
	$(BIN)/ruff check vpp4dc plugins tests benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis build *.egg-info plugins/*/*.egg-info
