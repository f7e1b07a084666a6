# FineVLA: `make demo` (set-up + main job on the embedded default) and `make test`.
SHELL := /bin/bash
.DEFAULT_GOAL := help

PY_VERSION  := 3.12.1
TOOLS       := $(CURDIR)/.tools
UV          := $(TOOLS)/bin/uv
VENV        := $(CURDIR)/.venv
PY          := $(VENV)/bin/python
DATA_ROOT   ?= $(CURDIR)/data
DEMO_SOURCES ?= sim sim_bimanual
UI_HOST     ?= 127.0.0.1
UI_PORT     ?= 3000
EXPERIMENT_OUT  ?= $(DATA_ROOT)/experiment
EXPERIMENT_ARGS ?=

export DAGSTER_HOME := $(DATA_ROOT)/dagster_home
export UV_COMPILE_BYTECODE := 1
export OMP_NUM_THREADS ?= 1
export HF_HUB_OFFLINE := 1
export TOKENIZERS_PARALLELISM := false
# The Vulkan driver (project-local Mesa lavapipe from scripts/setup_vulkan.sh) is found by
# finevla_policy/sim/vulkan.py itself, before SAPIEN is imported.

APT_PACKAGES := ffmpeg chromium chromium-driver postgresql

.PHONY: help setup system-deps python-env vulkan dagster-home demo test test-fast ui bench lint clean experiment

help:
	@echo "make demo   set everything up and run the main job on the embedded default"
	@echo "make test   set everything up and run all tests (slow end-to-end ones included)"
	@echo "make ui     start the Dagster UI on http://$(UI_HOST):$(UI_PORT)"
	@echo "make bench  run the benchmarks under benchmarks/"
	@echo "make experiment  the FG:Raw sweep (7 ratios x 2 heads, cpu preset) + evaluation + report"

setup: system-deps python-env vulkan dagster-home

system-deps:
	@missing=""; \
	command -v ffmpeg >/dev/null || missing="$$missing ffmpeg"; \
	command -v chromium >/dev/null || missing="$$missing chromium chromium-driver"; \
	command -v pg_ctl >/dev/null || ls /usr/lib/postgresql/*/bin/pg_ctl >/dev/null 2>&1 || missing="$$missing postgresql"; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(UV):
	python3.12 -m venv $(TOOLS) || python3 -m venv $(TOOLS)
	$(TOOLS)/bin/pip install -q uv

python-env: $(UV)
	$(UV) sync --frozen --extra dev --python $(PY_VERSION)

vulkan:
	@bash scripts/setup_vulkan.sh

dagster-home: python-env  # telemetry off, run monitoring on; an existing dagster.yaml is kept
	@$(PY) -m finevla_pipeline.instance $(DAGSTER_HOME) >/dev/null

experiment: setup  # resumable; EXPERIMENT_ARGS="--preset smoke ..." for a small run
	DAGSTER_HOME=$(EXPERIMENT_OUT)/dagster_home $(PY) scripts/run_experiment.py --out $(EXPERIMENT_OUT) $(EXPERIMENT_ARGS)

demo: setup
	$(PY) scripts/run_demo.py $(DEMO_SOURCES)

test: setup
	$(PY) -m pytest -q --timeout=900

test-fast: setup
	$(PY) -m pytest -q -m "not slow" --timeout=600

ui: setup
	$(PY) scripts/serve_ui.py --host $(UI_HOST) --port $(UI_PORT)

bench: setup
	$(PY) benchmarks/bench_ingest.py
	$(PY) benchmarks/bench_dtw.py
	$(PY) benchmarks/bench_eval.py
	$(PY) benchmarks/bench_train.py

lint: python-env
	$(VENV)/bin/ruff check finevla_pipeline finevla_policy tests benchmarks
	$(VENV)/bin/lint-imports

clean:
	rm -rf $(DATA_ROOT)
