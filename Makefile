# Set-up contract: every target creates .venv from a bare clone when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= results/night
export QT_QPA_PLATFORM ?= offscreen
export MPLBACKEND ?= Agg

.PHONY: night test bench app screenshots clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,app]'
	touch $(STAMP)

night: $(STAMP)  ## plan (and simulate) tonight at POGS with the bundled TLEs
	$(VENV)/bin/lcsim night --out $(OUT) --overwrite

test: $(STAMP)   ## the pytest suite (no GPU, no display, no network)
	$(PY) -m pytest -q

$(VENV)/.bench: $(STAMP) pyproject.toml
	$(PY) -m pip install -q -e '.[test,app,bench]'
	touch $(VENV)/.bench

bench: $(VENV)/.bench  ## benchmarks (with SEP and photutils as references): run time against error, tests/bench/RESULTS.md
	$(PY) tests/bench/run_all.py

app: $(STAMP)    ## the Qt desktop planner (on your display: the offscreen default above is for tests only)
	$(if $(filter file,$(origin QT_QPA_PLATFORM)),env -u QT_QPA_PLATFORM) $(PY) -m app.planner

screenshots: $(STAMP)  ## a PNG of each desk-app view in docs/screenshots/ (under Xvfb)
	PY=$(PY) sh scripts/screenshots.sh

clean:
	rm -rf $(VENV) results build *.egg-info
