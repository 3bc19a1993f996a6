# One entry point for every job. Each target sets up what it needs on a fresh machine first.
#   make test      set up, then run the whole test suite (what CI runs)
#   make demo      set up, then the main job on one machine; it keeps running and prints the console's address
#   make screenshots  the operator console at each stage of a task, docs/console/*.jpg
#   make schemas   export JSON Schema of every message to schemas/json/
#   make bench     every benchmark, results in bench/results/; make bench-<area> for one
#                  (make bench-load: 20 picks under two CPU burners)
#   make soak      200 picks in a row (make soak-quick: 10), bench/results/soak.json
#   make up/down   both machines' supervisors on this one (loopback, two routers, mTLS + ACL)
#   make certs     the CA and one certificate per principal in deploy/pki/ (idempotent)
#   make test-twohost  (root) the two-host deploy in network namespaces: the issue's attacks
#                  replayed, a pick across both, the link cut mid-pick: bench/results/twohost.json
#   make supervisord  write deploy/<machine>/supervisord.conf from deploy/system.toml
#   make eval      the dissertation's chapter-8 experiments in the sim: experiments/results/report.md
#   make fuzz      every query key driven by its JSON Schema plus byte mutations, 10,000 inputs per key
#                  (FUZZ_ARGS=--quick: 200), results in bench/results/fuzz.json; not part of make test
#   make train     generate training and held-back scenes (run/), train the learned segmenter,
#                  write services/vision/segmentation/weights/learned.pt and its model card

PYTHON_BIN ?= $(shell command -v python3.11 || command -v python3)
VENV       := .venv
PY         := $(VENV)/bin/python
STAMP      := $(VENV)/.installed


.PHONY: setup test demo screenshots schemas supervisord bench up down clean train eval certs test-twohost fuzz soak soak-quick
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
	$(PY) -m pytest -q --durations=25

demo: setup
	$(VENV)/bin/hitl demo --keep

# The console at each stage, as the README's pictures (docs/console/).
screenshots: setup
	$(PY) -m services.orchestrator.console.screenshots

schemas: setup
	$(PY) -m schemas.export

supervisord: setup
	$(PY) -m services.orchestrator.system

bench: setup
	$(PY) -m bench

bench-%: setup
	$(PY) -m bench $*

# Issue 14: 200 picks in a row, memory bounded, every failure explained (bench/results/soak.json).
# make bench-load: 20 picks and the arm-state stream under two CPU burners (bench/results/load.json).
# make bench-faults: kill -9 of each service and a router restart mid-pick (bench/results/faults.json).
soak: setup
	$(PY) -m bench.soak

soak-quick: setup
	$(PY) -m bench.soak --quick

# The chapter-8 experiments (issue 13): report in experiments/results/report.md.
eval: setup
	$(PY) -m experiments

# The learned segmenter (issue 12): scenes from the domain-randomized generator, seed 0 for training
# and seed 1 held back for the numbers in the model card; a fixed training seed and a fixed number
# of passes (6 x 2000 scenes x 8 clicks: about 40 min on 2 busy cores, the shipped weights' run), so
# the result does not depend on the machine's speed. The scenes are written by 2 processes.
TRAIN_DATA      := run/train-data
HELDBACK_DATA   := run/heldback-data
TRAIN_SCENES    ?= 2000
HELDBACK_SCENES ?= 200
TRAIN_EPOCHS    ?= 6
GEN_WORKERS     ?= 2
WEIGHTS         := services/vision/segmentation/weights/learned.pt

$(TRAIN_DATA)/manifest.json: | setup
	$(PY) -m services.sim generate --out $(TRAIN_DATA) --scenes $(TRAIN_SCENES) --seed 0 --workers $(GEN_WORKERS) --overwrite

$(HELDBACK_DATA)/manifest.json: | setup
	$(PY) -m services.sim generate --out $(HELDBACK_DATA) --scenes $(HELDBACK_SCENES) --seed 1 --workers $(GEN_WORKERS) --overwrite

train: setup $(TRAIN_DATA)/manifest.json $(HELDBACK_DATA)/manifest.json
	$(PY) -m services.vision.segmentation.train --data $(TRAIN_DATA) --heldback $(HELDBACK_DATA) \
		--out $(WEIGHTS) --epochs $(TRAIN_EPOCHS) --seed 0

# Fuzzing (issue 14 item 8): 0 crashes, 0 hangs, 0 arm motion on refused input, services alive.
FUZZ_ARGS ?=
fuzz: setup
	$(PY) -m bench.fuzz $(FUZZ_ARGS)

up: setup
	bash deploy/supervise.sh gpu-box up --loopback
	bash deploy/supervise.sh wheelchair up --loopback

certs:
	bash deploy/make-certs.sh

# Needs root (ip netns); about 2 minutes. Not part of `make test`.
test-twohost: setup
	PYTHONPATH=$(CURDIR) nice $(PY) deploy/twohost.py

down:
	bash deploy/supervise.sh wheelchair down
	bash deploy/supervise.sh gpu-box down

clean:
	rm -rf $(VENV) run .pytest_cache
