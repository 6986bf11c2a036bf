# agilesight developer targets. `make demo` and `make test` set up .venv when needed.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Label Studio and datumaro (CVAT's format library) each in a venv of their own, so that their pins
# never move the project's; the labelling-tool tests run them.
LS_VENV := .venv-labelstudio
DM_VENV := .venv-datumaro
# Ultralytics (the peer in benchmarks/bench_peer_yolo26.py and the anchor of bench_detector.py) in a benchmark-only
# venv: it needs torchvision, which does not import beside the project's torch pin.
BENCH_VENV := .venv-bench

.PHONY: setup demo test test-fast lint bench clean labelstudio datumaro bench-venv bench-anchor bench-peer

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

bench-venv: $(BENCH_VENV)/.installed

$(BENCH_VENV)/.installed:
	test -x $(BENCH_VENV)/bin/python || $(PY) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/pip install -q --upgrade pip
	$(BENCH_VENV)/bin/pip install -q torch==2.14.1 torchvision==0.29.1
	$(BENCH_VENV)/bin/pip install -q 'ultralytics==8.4.190' onnx==1.23.2 onnxruntime==1.32.0 'onnxslim>=0.1.71'
	touch $@

# Ultralytics' own YOLO26n-pose ONNX export (untrained, 448x416), the anchor of benchmarks/bench_detector.py
bench-anchor: runs/bench/yolo26n-pose.onnx

runs/bench/yolo26n-pose.onnx: $(BENCH_VENV)/.installed
	OMP_NUM_THREADS=1 $(BENCH_VENV)/bin/python benchmarks/bench_peer_yolo26.py _anchor --out $@

demo: setup
	$(BIN)/agilesight demo --out runs/demo --overwrite

# mypy reads the package as installed (calib/ → agilesight.calib, …, see pyproject's [tool.mypy]) from a tree of
# links that this target rebuilds: agilesight/'s entries and the domain and app folders in build/typecheck/agilesight.
TYPECHECK := build/typecheck/agilesight
DOMAINS := calib datasets vision tracking policy_runtime app

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	rm -rf $(TYPECHECK) && mkdir -p $(TYPECHECK)
	ln -s $(CURDIR)/agilesight/* $(TYPECHECK)/
	for d in $(DOMAINS); do ln -s $(CURDIR)/$$d $(TYPECHECK)/$$d; done
	$(BIN)/mypy

test: setup lint labelstudio datumaro
	$(BIN)/python -m pytest -q

test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow"

# the benchmarks' reference implementations (pyproject's [bench] extra) beside the venv's pins, which stay as they
# are; bench_peer_yolo26.py trains for an hour in the benchmark venv: `make bench-peer`, not part of `make bench`
bench: setup
	$(BIN)/pip install -q -r requirements-bench.txt -c requirements.txt -c requirements-dev.txt
	for f in benchmarks/bench_*.py; do \
	  case $$f in *bench_peer_yolo26.py) continue;; esac; $(BIN)/python $$f || exit 1; done

bench-peer: setup $(BENCH_VENV)/.installed
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_peer_yolo26.py

clean:
	rm -rf $(VENV) $(LS_VENV) $(DM_VENV) $(BENCH_VENV) build *.egg-info runs
