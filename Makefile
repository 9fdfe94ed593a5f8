# Two commands: `make study` (set up and run the whole study), `make test` (set up and test).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CORES ?= 2
CONFIG ?= config/config.yaml
# a study's report, relative to its workdir: reports/report.html (tanks), studies/cstr/reports/...
REPORT ?= reports/report.html

.PHONY: setup study study-cstr study-quadtank study-oscillator study-heated-body studies report test browser bench lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

# after the report, a check that every number of its captions is the study's (its config,
# tables or run summaries): ccmpc/report/captions.py
study: $(STAMP)
	$(BIN)/snakemake --cores $(CORES) --configfile $(CONFIG)
	$(MAKE) report

# the second process, the exothermic CSTR (writes everything under studies/cstr/)
study-cstr:
	$(MAKE) study CONFIG=config/cstr.yaml

# the quadruple tank (4 states, 2 pumps) in both of Johansson's settings: minimum phase
# (studies/quadtank/) and non-minimum phase (studies/quadtank_nmp/)
study-quadtank:
	$(MAKE) study CONFIG=config/quadtank.yaml
	$(MAKE) study CONFIG=config/quadtank_nmp.yaml

# two processes from their equations, each a module of its own (config/processes/): a lightly
# damped oscillator (studies/oscillator/) and a heated body of one state (studies/heated_body/);
# docs/own_process.md
study-oscillator:
	$(MAKE) study CONFIG=config/oscillator.yaml

study-heated-body:
	$(MAKE) study CONFIG=config/heated_body.yaml

studies: study study-cstr study-quadtank study-oscillator study-heated-body

report: $(STAMP)
	$(BIN)/snakemake --cores $(CORES) --configfile $(CONFIG) --report $(REPORT)
	$(BIN)/python -m ccmpc.report.captions --configfile $(CONFIG) --report $(REPORT)

# two pytest-xdist workers, one test file each at a time, the slowest files first
# (tests/conftest.py); PYTEST_WORKERS=0 runs the suite in one process
PYTEST_WORKERS ?= 2
test: $(STAMP) browser
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=12

# The browser tests need Debian's chromium: installed with apt when missing and apt is usable
# (as root, e.g. in CI); otherwise one line says how to get them, and they are skipped (with
# CI=true every skip is a failure: tests/prerequisites.py).
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing chromium (apt-get) for the browser tests"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
	      apt-get install -y -qq chromium >/dev/null) \
	      || echo "chromium could not be installed: the browser tests will be skipped"; \
	  else echo "chromium not found: the browser tests will be skipped; get them with" \
	    "\`sudo make browser\` (or \`sudo apt-get install -y chromium\`)"; fi; }

bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

# snakemake --lint always asks for a conda environment per rule; the study deliberately runs in
# the pinned .venv, so that one notice is accepted and any other lint fails the target.
lint: $(STAMP)
	$(BIN)/ruff check ccmpc tests workflow/scripts bench
	@out=$$($(BIN)/snakemake --lint --cores 1 2>&1); \
	if echo "$$out" | grep -E '^ +\* ' | grep -vq 'conda environment or container'; then \
	  echo "$$out"; exit 1; \
	else echo "snakemake --lint: clean (apart from the conda/container notice: the study uses .venv)"; fi

clean:
	rm -rf results logs benchmarks .snakemake reports/*.html studies
