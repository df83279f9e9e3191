# gift: `make pipeline` reproduces the embedded experiment matrix; `make test` runs the test suite.
SHELL := /bin/bash
.DEFAULT_GOAL := help
APT_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libosmesa6
VENV = $(shell scripts/setup_env.sh)
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1
export PREFECT_HOME := $(CURDIR)/.prefect
export PREFECT_SERVER_ANALYTICS_ENABLED := false
# a flow run without a server starts Prefect's own; its 20 s default timed out on 2 loaded cores
export PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS ?= 120
# Prefect logs INFO to its UI; the terminal shows warnings only
export PREFECT_LOGGING_LEVEL ?= INFO
export PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL ?= WARNING
export MLFLOW_ALLOW_FILE_STORE := true
export PYTHONPATH := $(CURDIR)
RUN = PATH="$(VENV)/bin:$$PATH"
PREFECT_PORT ?= 4200
MLFLOW_PORT ?= 5000

help:
	@echo "make pipeline  install (once) and run every DVC stage of the embedded default, one per core at once"
	@echo "               (PROFILE=NAME: of params.yaml merged with profiles/NAME.yaml, e.g. PROFILE=goal_hidden)"
	@echo "make test      install (once) and run the test suite"
	@echo "make test-fast the fast unit tests only"
	@echo "make bench     run the speed benches in bench/ (the diagnostics are run by hand)"
	@echo "make serve     local Prefect server on 127.0.0.1:$(PREFECT_PORT) serving the deployments"
	@echo "make ui        MLflow UI on 127.0.0.1:$(MLFLOW_PORT)"

system-deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then echo "[setup] apt-get install$$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; fi

setup: system-deps
	@scripts/setup_env.sh >/dev/null
	@[ -x "$(VENV)/bin/gift" ] || { printf '#!/bin/sh\n# the gift CLI of the clone you run it in (from its root)\nexec "%s/bin/python" -m tasks.cli "$$@"\n' "$(VENV)" > "$(VENV)/bin/gift"; chmod +x "$(VENV)/bin/gift"; }
	@git config user.email >/dev/null || git config user.email "gift@localhost"
	@git config user.name >/dev/null || git config user.name "gift"
	@[ -d .dvc ] || $(RUN) dvc init -q

# PROFILE=NAME first merges profiles/NAME.yaml into params.yaml (`gift use-profile`; run it in its own clone)
pipeline: setup
	$(if $(PROFILE),$(RUN) python -m tasks.cli use-profile $(PROFILE))
	$(RUN) python -m tasks.cli pipeline

# TESTS picks what to run, e.g. make test TESTS="tests/test_report.py -k rows"
TESTS ?= tests
# pytest-xdist workers (one per core); the smoke pipeline's tests share one worker (tests/conftest.py)
TEST_WORKERS ?= auto
PYTEST = $(RUN) python -m pytest -q -p no:cacheprovider -n $(TEST_WORKERS) --dist loadgroup

test: setup
	$(PYTEST) $(TESTS)

test-fast: setup
	$(PYTEST) -m "not slow" $(TESTS)

# the speed benches: the diagnostic ones (marked "# bench: diagnostic") need a pipeline repo or hours
SPEED_BENCHES = $(shell grep -L '^# bench: diagnostic' bench/*.py)

bench: setup
	@for b in $(SPEED_BENCHES); do echo "== $$b"; $(RUN) python $$b || exit 1; done

serve: setup
	$(RUN) python -m flows.serve --port $(PREFECT_PORT)

ui: setup
	$(RUN) python -m tasks.cli ui --port $(MLFLOW_PORT)

.PHONY: help system-deps setup pipeline test test-fast bench serve ui
