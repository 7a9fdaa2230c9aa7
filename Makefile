# Two entry points for a fresh machine (see README "Quickstart"):
#   make demo   create .venv, install vpp4dc + the OpenCV plugin, run `vpp4dc demo`
#   make test   create .venv, install the dev extras and every plugin, run the test suite
#   make docs   build the documentation site (mkdocs --strict) into build/site
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
PIP := $(BIN)/python -m pip
# torch is pinned for dev/CI installs: this exact version installs a CPU build from local disk
TORCH ?= torch==2.13.0
CORE_STAMP := $(VENV)/.installed-core
DEV_STAMP := $(VENV)/.installed-dev

.PHONY: demo test docs install bench lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(CORE_STAMP): $(BIN)/python pyproject.toml plugins/vpp4dc-opencv/pyproject.toml
	$(PIP) install --quiet -e ".[demo,testing]" -e plugins/vpp4dc-opencv
	touch $(CORE_STAMP)

$(DEV_STAMP): $(CORE_STAMP) plugins/vpp4dc-torch/pyproject.toml plugins/vpp4dc-onnx/pyproject.toml contrib/vpp4dc-census/pyproject.toml
	$(PIP) install --quiet "$(TORCH)" -e ".[ray]" -e "plugins/vpp4dc-torch[export,safetensors]" -e "plugins/vpp4dc-onnx[testing]" -e contrib/vpp4dc-census
	touch $(DEV_STAMP)

install: $(DEV_STAMP)

demo: $(CORE_STAMP)
	$(BIN)/vpp4dc demo

test: $(DEV_STAMP)
	$(BIN)/python -m pytest -q

docs: $(CORE_STAMP)
	$(PIP) install --quiet -e ".[docs]"
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

bench: $(DEV_STAMP)
	$(BIN)/python benchmarks/bench_projector.py

lint: $(CORE_STAMP)
	$(PIP) install --quiet ruff
	$(BIN)/ruff check vpp4dc plugins tests benchmarks contrib

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis build *.egg-info plugins/*/*.egg-info contrib/*/*.egg-info
