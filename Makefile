# The README's two commands: `make run` (set up, then run the main job) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup run test lint bench compose mutations

$(BIN)/upaa: pyproject.toml setup.py
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	touch $(BIN)/upaa

setup: $(BIN)/upaa

run: setup
	$(BIN)/upaa up --controller upaa --scenario pushing --summary summary.json

test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/upaa bench

# docker compose with this installation's credentials (generated on first use, docker-compose.yml),
# the containers running as the owner of their 0600 files.
compose: setup
	$(BIN)/upaa secrets init --if-missing
	UPAA_UID=$$(id -u) UPAA_GID=$$(id -g) docker compose up --build

mutations: setup  # remove each safety mechanism in a copy of the tree: the named tests must fail
	$(BIN)/python tests/mutations.py
