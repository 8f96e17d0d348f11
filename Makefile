# Two set-up commands: `make serve` and `make test`. Everything else is for developers.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
PY := $(VENV)/bin/python
EXTRAS ?= serve,sim,train,dev
STAMP := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))
comma := ,
OUT ?= out

.PHONY: venv serve demo test lint format bench loadtest clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# Re-install whenever the project metadata or the pinned set changes.
$(STAMP): pyproject.toml requirements/constraints.txt clients/python/pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -c requirements/constraints.txt -e ".[$(EXTRAS)]"
	$(PY) -m pip install --quiet -c requirements/constraints.txt -e "clients/python[grpc,pictures]"
	touch $@

venv: $(STAMP)

# The main job: the REST (:8000, docs at /docs) and gRPC (:8001) grasp service with the
# bundled default model from model_store/.
serve: $(STAMP)
	@echo "make serve: starting the grasp service: REST http://localhost:8000 (docs: /docs), gRPC :8001"
	$(VENV)/bin/ffhflow serve --model-store model_store

# The geometry demo that was the main job before the service existed.
demo: $(STAMP)
	$(VENV)/bin/ffhflow hand urdf -o $(OUT)/hand.urdf
	$(VENV)/bin/ffhflow render --object tests/testdata/ycb/YcbMustardBottle/model.urdf --views 4 --out $(OUT)/render

# pytest exits 5 when it collects nothing: treat that as a failure so CI never passes on nothing.
test: $(STAMP)
	@$(PY) -m pytest $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

# Speed is measured by scripts, not asserted in tests; results go into docs/benchmarks.md.
bench: $(STAMP)
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 taskset -c 0 $(PY) benchmarks/bench_bps.py
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 taskset -c 0 $(PY) benchmarks/bench_collision.py
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 taskset -c 0 $(PY) benchmarks/bench_trials.py
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 taskset -c 0 $(PY) benchmarks/bench_datagen.py
	$(PY) benchmarks/bench_pipeline.py
	$(PY) benchmarks/bench_collision_free.py

# Open-loop load tests (loadtests/README.md): starts its own server with the default model on
# free loopback ports, runs the standard scenarios of loadtests/budgets.toml (~2 min), prints
# the verdict (exit 1 when a budget is missed), writes out/loadtest/report.md + a PNG, stops it.
loadtest: $(STAMP)
	$(PY) -m loadtests standard --model-store model_store --out $(OUT)/loadtest

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache
