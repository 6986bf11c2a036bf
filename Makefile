# agilesight developer targets. `make demo` and `make test` set up .venv when needed.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Label Studio and datumaro (CVAT's format library) each in a venv of their own, so that their pins
# never move the project's; the labelling-tool tests run them.
LS_VENV := .venv-labelstudio
DM_VENV := .venv-datumaro

.PHONY: setup demo test test-fast lint bench clean labelstudio datumaro

setup: $(STAMP)

$(STAMP): requirements.txt requirements-dev.txt pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -r requirements.txt -r requirements-dev.txt
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

labelstudio: $(LS_VENV)/.installed

$(LS_VENV)/.installed:
	test -x $(LS_VENV)/bin/python || $(PY) -m venv $(LS_VENV)
	$(LS_VENV)/bin/pip install -q label-studio==1.23.2 'sentry-sdk<3'
	touch $@

datumaro: $(DM_VENV)/.installed

$(DM_VENV)/.installed:
	test -x $(DM_VENV)/bin/python || $(PY) -m venv $(DM_VENV)
	$(DM_VENV)/bin/pip install -q 'datumaro==1.13.*'
	touch $@

demo: setup
	$(BIN)/agilesight demo --out runs/demo --overwrite

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: setup lint labelstudio datumaro
	$(BIN)/python -m pytest -q

test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow"

# the benchmarks' reference implementations (pyproject's [bench] extra) beside the venv's pins, which stay as they are
bench: setup
	$(BIN)/pip install -q -r requirements-bench.txt -c requirements.txt -c requirements-dev.txt
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) $(LS_VENV) $(DM_VENV) build *.egg-info runs
