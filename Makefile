# The README's two commands: `make run` (set up, then run the main job) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup run test lint bench compose mutations

$(BIN)/upaa: pyproject.toml setup.py
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	$(BIN)/python -c "import upaa.common.law.compiled, upaa.common.model.ik"  # fill numba's cache once
	touch $(BIN)/upaa

setup: $(BIN)/upaa

run: setup
	$(BIN)/upaa up --controller upaa --scenario pushing --summary summary.json

test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/upaa bench

# docker compose (its one-shot `secrets` service generates the credentials on first use), real-time
# where the daemon grants it: the rtprio ulimit (deploy/compose.rt.yml), else the cgroups' real-time
# CPU time (deploy/compose.rt-cgroup.yml), else unprioritised (docs/deployment.md, "Real-time settings").
COMPOSE ?= $(shell docker compose version >/dev/null 2>&1 && echo "docker compose" || echo docker-compose)
FIFO := python -c "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
compose:
	$(COMPOSE) build secrets
	if docker run --rm --ulimit rtprio=99 --ulimit memlock=-1 upaa:dev true 2>/dev/null; \
	then $(COMPOSE) -f docker-compose.yml -f docker-compose.override.yml -f deploy/compose.rt.yml up; \
	elif docker run --rm --user root --cap-add SYS_NICE --cpu-rt-period 10000 --cpu-rt-runtime 1000 \
	    upaa:dev $(FIFO) 2>/dev/null; \
	then $(COMPOSE) -f docker-compose.yml -f docker-compose.override.yml -f deploy/compose.rt-cgroup.yml up; \
	else $(COMPOSE) up; fi

mutations: setup  # remove each safety mechanism in a copy of the tree: the named tests must fail
	$(BIN)/python tests/mutations.py
