# Two entry points for a fresh machine (see README "Quickstart"):
#   make demo   create .venv, install the light path: vpp4dc[demo] (its OpenCV matchers sgm/bm are built in)
#               and plugins/vpp4dc-onnx (ONNX Runtime and the shipped network; no torch), run `vpp4dc demo`
#   make test   create .venv, install the dev extras and every plugin, run the test suite
#   make test-core  the suite in a fresh core-only venv (a built wheel of vpp4dc[demo,testing]:
#               no plugins, no torch, no onnxruntime), as after a plain `pip install vpp4dc`
#   make typecheck  mypy on vpp4dc/ and the plugins (0 errors)
#   make docs   build the documentation site (mkdocs --strict) into build/site and check it
#   make figures  redraw the documentation's figures (docs/img) with vpp4dc itself
#   make screenshots  the site's pages and an eval report in headless Chromium (docs/img/screenshots)
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
PIP := $(BIN)/python -m pip
# torch is pinned for dev/CI installs: this exact version installs a CPU build from local disk
TORCH ?= torch==2.13.0
CORE_STAMP := $(VENV)/.installed-core
DEV_STAMP := $(VENV)/.installed-dev
DEMO_STAMP := $(VENV)/.installed-demo
# make test-core: a copy of the sources (so the wheel build leaves no build/ or egg-info in the
# tree) and a venv, both under build/
CORE_ONLY := build/core-only

.PHONY: demo test test-core typecheck docs figures screenshots install bench lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(CORE_STAMP): $(BIN)/python pyproject.toml
	$(PIP) install --quiet -e ".[demo]"
	touch $(CORE_STAMP)

$(DEV_STAMP): $(CORE_STAMP) plugins/vpp4dc-torch/pyproject.toml plugins/vpp4dc-onnx/pyproject.toml contrib/vpp4dc-census/pyproject.toml
	$(PIP) install --quiet "$(TORCH)" "plyfile>=1.0" -e ".[testing,ray,h5,docs]" -e "plugins/vpp4dc-torch[export,safetensors]" -e "plugins/vpp4dc-onnx[testing]" -e contrib/vpp4dc-census
	touch $(DEV_STAMP)

# the demo's light path: the core and the ONNX Runtime plugin with the shipped network, no torch
$(DEMO_STAMP): $(CORE_STAMP) plugins/vpp4dc-onnx/pyproject.toml
	$(PIP) install --quiet -e plugins/vpp4dc-onnx
	touch $(DEMO_STAMP)

install: $(DEV_STAMP)

demo: $(DEMO_STAMP)
	$(BIN)/vpp4dc demo

test: $(DEV_STAMP)
	$(BIN)/python -m pytest -q

# `pytest`, not `python -m pytest`: the working directory stays off sys.path, so the tests import
# the installed wheel, not the source tree
test-core:
	rm -rf $(CORE_ONLY) && mkdir -p $(CORE_ONLY)/src
	cp -r vpp4dc pyproject.toml setup.py README.md $(CORE_ONLY)/src/
	find $(CORE_ONLY)/src \( -name __pycache__ -o -name '*.so' \) -prune -exec rm -rf {} +
	$(PYTHON) -m venv $(CORE_ONLY)/venv
	$(CORE_ONLY)/venv/bin/python -m pip install --quiet "./$(CORE_ONLY)/src[demo,testing]"
	$(CORE_ONLY)/venv/bin/pytest -q -p no:cacheprovider tests

# mypy on the core and the plugins (the package ships py.typed): 0 errors is the bar
typecheck: $(DEV_STAMP)
	$(PIP) install --quiet "mypy>=1.10"
	$(BIN)/python -m mypy vpp4dc plugins/vpp4dc-torch/vpp4dc_torch plugins/vpp4dc-onnx/vpp4dc_onnx

# --strict fails on broken links and cross-references; check_site.py on literal Sphinx roles in
# the HTML, home-page links to missing pages and missing images (docstrings are Markdown with
# autorefs links: tools/docstring_roles.py converts any Sphinx role that comes back)
SITE_CHECK ?=
docs: $(CORE_STAMP)
	$(PIP) install --quiet -e ".[docs]"
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict
	$(BIN)/python tools/check_site.py build/site $(SITE_CHECK)

# the documentation's figures (docs/img), drawn by vpp4dc on the embedded sample with the shipped network
figures: $(DEMO_STAMP)
	$(BIN)/python docs/make_figures.py

# needs Chromium from the system packages (Debian: apt-get install chromium); the report is an
# eval of a KITTI DC folder (default: the ../shared frames; SHOTS_DATA=DIR for another)
SHOTS_DATA ?= ../shared/data/kitti_dc
screenshots: docs
	rm -rf build/shots-eval
	$(BIN)/vpp4dc eval $(SHOTS_DATA) --density 0.05 --method vpp:sgm:adaptive --method linear --units kitti -q -o build/shots-eval
	$(BIN)/python tools/screenshots.py build/site docs/img/screenshots --report build/shots-eval
	@echo "the report shows its dataset's absolute path: check it before committing the screenshots"

bench: $(DEV_STAMP)
	$(BIN)/python benchmarks/bench_projector.py

lint: $(CORE_STAMP)
	$(PIP) install --quiet ruff
	$(BIN)/ruff check vpp4dc plugins tests benchmarks contrib

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis build *.egg-info plugins/*/*.egg-info contrib/*/*.egg-info
