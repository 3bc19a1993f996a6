# One entry point for every job. Each target sets up what it needs on a fresh machine first.
#   make test      set up, then run the whole test suite (what CI runs)
#   make demo      set up, then the main job on one machine
#   make schemas   export JSON Schema of every message to schemas/json/
#   make bench     every benchmark, results in bench/results/; make bench-<area> for one
#   make up/down   both machines' supervisors on this one (loopback, two routers)
#   make supervisord  write deploy/<machine>/supervisord.conf from deploy/system.toml

PYTHON_BIN ?= $(shell command -v python3.11 || command -v python3)
VENV       := .venv
PY         := $(VENV)/bin/python
STAMP      := $(VENV)/.installed


.PHONY: setup test demo schemas supervisord bench up down clean
.DEFAULT_GOAL := test

setup: $(STAMP)

# Re-install whenever the dependency list changes.
$(STAMP): pyproject.toml deploy/install-system-deps.sh
	bash deploy/install-system-deps.sh
	test -x $(PY) || $(PYTHON_BIN) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

test: setup
	$(PY) -m pytest -q

demo: setup
	$(VENV)/bin/hitl demo

schemas: setup
	$(PY) -m schemas.export

supervisord: setup
	$(PY) -m services.orchestrator.system

bench: setup
	$(PY) -m bench

bench-%: setup
	$(PY) -m bench $*

up: setup
	bash deploy/supervise.sh gpu-box up --loopback
	bash deploy/supervise.sh wheelchair up --loopback

down:
	bash deploy/supervise.sh wheelchair down
	bash deploy/supervise.sh gpu-box down

clean:
	rm -rf $(VENV) run .pytest_cache
