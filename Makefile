# rebartie: plan robotic rebar tying from a 3D scan.  `make help` lists the targets.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PACKAGES := shared services/perception services/pose_sampler services/sequencer
STAMP := $(VENV)/.installed
DEMO_DIR ?= out/demo

.PHONY: help setup demo test lint format bench clean compose-test scale-test

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

setup: $(STAMP) ## create .venv and install every package (also the system library open3d needs)

$(STAMP): constraints.txt requirements-dev.txt $(addsuffix /pyproject.toml,$(PACKAGES))
	@bash scripts/system-deps.sh
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q -c constraints.txt -r requirements-dev.txt $(addprefix -e ,$(PACKAGES))
	@touch $@

demo: setup ## run the main job on a generated 16-node scan with obstacles
	@bash scripts/demo.sh $(DEMO_DIR)

# One thread per torch/OpenMP op: the tests run several processes on few cores, where
# multi-threaded small ops wait for busy cores (the suite ran several times slower).
test: setup ## run the test suite
	OMP_NUM_THREADS=1 $(PY) -m pytest -q

lint: setup ## ruff lint and format check, mypy on the shared package
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	cd shared/src && ../../$(VENV)/bin/mypy --config-file ../../mypy.ini -p rebartie.shared

format: setup ## apply ruff's formatting and fixes
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

compose-test: setup ## build the images, run the compose stack end to end (podman or docker; not in CI)
	@bash deploy/test-compose.sh

scale-test: setup ## compose stack with 1 and 2 samplers, 2 sequencers on PostgreSQL: scale-out figures (not in CI)
	@bash deploy/scale-test.sh

bench: setup ## print speed and memory figures of each part
	@bash scripts/bench.sh

.PHONY: reliability
reliability: setup ## bad input, faults, security, load on the real stack; prints the figures
	@bash scripts/reliability.sh

clean: ## remove the venv and generated outputs
	rm -rf $(VENV) out .pytest_cache .ruff_cache
