# torch-sfa: every target sets up what it needs on first use.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
TORCH_PIN := torch==2.13.0

.PHONY: install test docs-check lint format bench bench-ppo bench-eval clean help

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed 's/:.*## /\t/' | column -t -s "$$(printf '\t')"

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first, pinned: a bare requirement would pull a multi-GB CUDA build.
	$(PY) -m pip install -q $(TORCH_PIN)
	$(PY) -m pip install -q -e '.[rl,dev,study,zoo]'
	touch $(STAMP)

install: $(STAMP)  ## create .venv with torch (CPU) and the project

# two processes (pytest-xdist); the tests that start Ray share one (their xdist_group)
test: $(STAMP)  ## run the test suite
	MPLBACKEND=Agg $(PY) -m pytest tests -n 2 --dist loadgroup

docs-check: $(STAMP)  ## fail if README or docs/ quote a generated table's figure with another value
	$(PY) -m pytest -q tests/test_docs.py

lint: $(STAMP)  ## ruff check and ruff format --check
	$(VENV)/bin/ruff check torch_sfa agents envs experiments tests
	$(VENV)/bin/ruff format --check torch_sfa agents envs experiments tests

format: $(STAMP)
	$(VENV)/bin/ruff format torch_sfa agents envs experiments tests

bench: $(STAMP)  ## hSFA fit/transform throughput beside sklearn-sfa and NatureCNN
	$(PY) -m pip install -q -e '.[bench]'
	$(PY) -m experiments.bench_hsfa

bench-ppo: $(STAMP)  ## PPO env steps/s: the default rollout against --paper-exact and the bare env
	$(PY) -m experiments.bench_ppo

bench-eval: $(STAMP)  ## evaluation time: SB3's one environment against 16 seeded ones (RUN=make starmaze's run)
	$(PY) -m experiments.bench_eval $(RUN)

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache

# ---- the paper's StarMaze experiment: data -> hSFA -> PPO -> evaluation -----------------------
# Data and the fitted hSFA are files, so a second `make starmaze` reuses them; training resumes
# from the run's latest checkpoint (or reports it done). Override e.g. `make starmaze STEPS=200000`.
# Training keeps the paper's update schedule (128 fresh steps per update) with 16 environments
# x 8 steps in 2 worker processes; TRAIN_FLAGS="--precompute-features --paper-exact" for the
# paper's one environment.
STEPS    ?= 1000000
SEED     ?= 0
FRAMES   ?= 80000
EPISODES ?= 100
# hSFA features computed once per step (docs/agents.md); TRAIN_FLAGS= keeps them in the policy
TRAIN_FLAGS ?= --precompute-features
STARMAZE_DATA := data/starmaze_train.npz
STARMAZE_HSFA := models/starmaze_hsfa.pt
STARMAZE_RUN  := runs/StarMazeArm_hsfa_s$(SEED)

.PHONY: starmaze

$(STARMAZE_DATA): | $(STAMP)
	$(PY) -m envs.collect --env MiniWorld-StarMaze-v0 --steps $(FRAMES) --seed 0 --out $@

$(STARMAZE_HSFA): $(STARMAZE_DATA) | $(STAMP)
	$(PY) -m experiments.fit_hsfa --data $< --out $@ --overwrite

models/starmaze_pca.pt: $(STARMAZE_DATA) | $(STAMP)
	$(PY) -m experiments.fit_pca --data $< --out $@ --overwrite

starmaze: $(STARMAZE_HSFA) | $(STAMP)  ## the paper's main run: hSFA + PPO on StarMazeArm (STEPS=1000000)
	$(PY) -m experiments.train --env MiniWorld-StarMazeArm-v0 --extractor hsfa \
		--model $(STARMAZE_HSFA) --steps $(STEPS) --seed $(SEED) --run-dir $(STARMAZE_RUN) \
		--resume $(TRAIN_FLAGS)
	$(PY) -m experiments.evaluate $(STARMAZE_RUN) --episodes $(EPISODES) --overwrite \
		--video $(STARMAZE_RUN)/episode.gif
	@echo "The agent: $(STARMAZE_RUN)/model.zip (PPO.load it; it acts on raw observations)"
	@echo "Its first evaluation episode: $(STARMAZE_RUN)/episode.gif"
	@echo "TensorBoard logs: $(STARMAZE_RUN)/tb"
	@echo "view them with:   $(VENV)/bin/tensorboard --logdir $(STARMAZE_RUN)/tb"

# ---- the default rollout against --paper-exact: same hSFA, seeds and step budget -------------
# Long (a default run took 5.6 min, a paper-exact one 12.4 min): PPO + hSFA on StarMazeArm
# (each with its own PPO defaults: the default rollout without advantage normalisation and
# with entropy 0.003, docs/reliability.md),
# SCHEDULE_SEEDS each way,
# evaluated, then tabled into docs/results.md's "schedule" section by experiments.report.
SCHEDULE_STEPS ?= 300000
SCHEDULE_SEEDS ?= 0 1
SCHEDULE_DIR   := runs/schedule
.PHONY: compare-schedules

compare-schedules: $(STARMAZE_HSFA) | $(STAMP)  ## default rollout vs --paper-exact, 2 seeds x 300k steps (long)
	for seed in $(SCHEDULE_SEEDS); do \
		for mode in default paper-exact; do \
			run=$(SCHEDULE_DIR)/StarMazeArm_hsfa_$${mode}_s$$seed; \
			$(PY) -m experiments.train --env MiniWorld-StarMazeArm-v0 --extractor hsfa \
				--model $(STARMAZE_HSFA) --precompute-features --steps $(SCHEDULE_STEPS) \
				--seed $$seed --run-dir $$run --resume --no-progress \
				$$([ $$mode = paper-exact ] && echo --paper-exact) || exit 1; \
			$(PY) -m experiments.evaluate $$run --episodes $(EPISODES) --no-random --overwrite || exit 1; \
		done; \
	done
	$(PY) -m experiments.report --all --section schedule

# ---- does every seed learn? One arm of docs/reliability.md's controlled experiments ---------
# ARM names the folder runs/arms/ARM, ARM_FLAGS are its experiments.train flags; two seeds at a
# time, one thread each (about 6 minutes a run here, two at once). E.g.
#   make arm ARM=advnorm ARM_FLAGS=--advantage-norm
ARM       ?= default
ARM_FLAGS ?=
ARM_SEEDS ?= 20 21 22 23 24 25 26 27
ARM_STEPS ?= 150000
.PHONY: arm

arm: $(STARMAZE_HSFA) | $(STAMP)  ## one arm of the reliability experiments: 8 seeds x 150k steps (long)
	printf '%s\n' $(ARM_SEEDS) | xargs -P 2 -I{} $(PY) -m experiments.train \
		--env MiniWorld-StarMazeArm-v0 --extractor hsfa --model $(STARMAZE_HSFA) \
		--precompute-features --steps $(ARM_STEPS) --seed {} --resume --no-progress \
		--threads 1 --run-dir runs/arms/$(ARM)/StarMazeArm_hsfa_s{} $(ARM_FLAGS)
	$(PY) -m experiments.report --all --section arms

# ---- one cell of seeds: a task and an extractor, SEEDS x STEPS, two at a time, evaluated -----
# Its table goes into SECTION of DOC (docs/results.md). E.g. the paper's second task at its length:
#   make seeds TASK=StarMazeRandom STEPS=2000000 SEEDS="0 1 2" DIR=runs/starmaze_random \
#       SECTION=starmaze-random
#   make seeds EXTRACTOR=hsfa-online EXTRACTOR_FLAGS= SEEDS="10 11 12 13 14" DIR=runs/online \
#       SECTION=online-seeds DOC=docs/reliability.md
TASK            ?= StarMazeArm
EXTRACTOR       ?= hsfa
EXTRACTOR_FLAGS ?= --model $(STARMAZE_HSFA) --precompute-features
SEEDS           ?= 0 1 2
DIR             ?= runs/cell
SECTION         ?= cell
DOC             ?= docs/results.md
.PHONY: seeds reliability

seeds: $(STARMAZE_HSFA) | $(STAMP)  ## SEEDS x STEPS of one TASK and EXTRACTOR, evaluated and tabled (long)
	printf '%s\n' $(SEEDS) | xargs -P 2 -I{} $(PY) -m experiments.train \
		--env MiniWorld-$(TASK)-v0 --extractor $(EXTRACTOR) $(EXTRACTOR_FLAGS) \
		--steps $(STEPS) --seed {} --resume --no-progress --threads 1 \
		--run-dir $(DIR)/$(TASK)_$(EXTRACTOR)_s{}
	for seed in $(SEEDS); do \
		$(PY) -m experiments.evaluate $(DIR)/$(TASK)_$(EXTRACTOR)_s$$seed \
			--episodes $(EPISODES) --no-random --overwrite --no-progress || exit 1; \
	done
	$(PY) -m experiments.report $(DIR) --section $(SECTION) --out $(DOC)

# the acceptance of the defaults: 10 seeds never used elsewhere, 300k steps, evaluated
reliability:  ## default settings on 10 new seeds x 300k steps, evaluated (long)
	$(MAKE) seeds SEEDS="10 11 12 13 14 15 16 17 18 19" STEPS=300000 DIR=runs/reliability \
		SECTION=reliability

# ---- the whole study: data, fits, representation analysis, PPO runs, evaluation, report ------
# Steps run as Ray tasks on this machine's cores (ADDRESS=host:port joins a running cluster);
# each prints the plan with its expected time first; finished steps are skipped and training
# resumes, so an interrupted study continues where it stopped.
# Plan only: $(PY) -m experiments.reproduce --scale paper --dry-run --cores 64
ADDRESS ?=
STUDY_FLAGS = $(if $(ADDRESS),--address $(ADDRESS),)
.PHONY: reproduce reproduce-medium reproduce-online reproduce-small reproduce-smoke results

reproduce: $(STAMP)  ## the whole study at the paper's size (80k frames, 5 seeds, 1-2M steps: days on a CPU)
	$(PY) -m experiments.reproduce --scale paper $(STUDY_FLAGS)

reproduce-medium: $(STAMP)  ## the StarMaze tasks, 4 extractors x 3 seeds x 300k steps, into docs/results.md (hours)
	$(PY) -m experiments.reproduce --scale medium $(STUDY_FLAGS)

reproduce-online: $(STAMP)  ## no dataset: online hSFA and NatureCNN + slowness beside hSFA and NatureCNN, StarMazeArm, 2 seeds x 300k steps (hours)
	$(PY) -m experiments.reproduce --scale online $(STUDY_FLAGS)

reproduce-small: $(STAMP)  ## the study at reduced size (20k frames, 2 seeds, 15k steps)
	$(PY) -m experiments.reproduce --scale small $(STUDY_FLAGS)

reproduce-smoke: $(STAMP)  ## every kind of step on 1,000 frames and 512 PPO steps (minutes; measures nothing)
	$(PY) -m experiments.reproduce --scale smoke $(STUDY_FLAGS)

results: $(STAMP)  ## rewrite every generated table and plot in docs/ from the records in runs/ and reports/
	$(PY) -m experiments.report --all
