# torch-sfa: every target sets up what it needs on first use.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
TORCH_PIN := torch==2.13.0

.PHONY: install test lint format bench clean help

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed 's/:.*## /\t/' | column -t -s "$$(printf '\t')"

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first, pinned: a bare requirement would pull a multi-GB CUDA build.
	$(PY) -m pip install -q $(TORCH_PIN)
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)  ## create .venv with torch (CPU) and the project

test: $(STAMP)  ## run the test suite
	MPLBACKEND=Agg $(PY) -m pytest tests

lint: $(STAMP)  ## ruff
	$(VENV)/bin/ruff check torch_sfa agents envs experiments tests

format: $(STAMP)
	$(VENV)/bin/ruff format torch_sfa agents envs experiments tests

bench: $(STAMP)  ## hSFA fit/transform throughput beside sklearn-sfa and NatureCNN
	$(PY) -m pip install -q -e '.[bench]'
	$(PY) -m experiments.bench_hsfa

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache

# ---- the paper's StarMaze experiment (issue 4): data -> hSFA -> PPO -> evaluation -------------
# Data and the fitted hSFA are files, so a second `make starmaze` reuses them; training resumes
# from the run's latest checkpoint (or reports it done). Override e.g. `make starmaze STEPS=200000`.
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
	$(PY) -m experiments.fit_hsfa --data $< --out $@

models/starmaze_pca.pt: $(STARMAZE_DATA) | $(STAMP)
	$(PY) -m experiments.fit_pca --data $< --out $@

starmaze: $(STARMAZE_HSFA) | $(STAMP)  ## the paper's main run: hSFA + PPO on StarMazeArm (STEPS=1000000)
	$(PY) -m experiments.train --env MiniWorld-StarMazeArm-v0 --extractor hsfa \
		--model $(STARMAZE_HSFA) --steps $(STEPS) --seed $(SEED) --run-dir $(STARMAZE_RUN) \
		--resume $(TRAIN_FLAGS)
	$(PY) -m experiments.evaluate $(STARMAZE_RUN) --episodes $(EPISODES)
	@echo "TensorBoard logs: $(STARMAZE_RUN)/tb"
	@echo "view them with:   $(VENV)/bin/tensorboard --logdir $(STARMAZE_RUN)/tb"

# ---- the whole study (issue 5): data, fits, representation analysis, PPO runs, report -------
# Each prints every step with its expected time on a 2-core CPU before it starts; finished
# steps are skipped and training resumes, so an interrupted study continues where it stopped.
# Plan only: $(PY) -m experiments.reproduce --scale paper --dry-run
.PHONY: reproduce reproduce-small reproduce-smoke results

reproduce: $(STAMP)  ## the whole study at the paper's size (80k frames, 5 seeds, 1-2M steps: days on a CPU)
	$(PY) -m experiments.reproduce --scale paper

reproduce-small: $(STAMP)  ## the study at reduced size (20k frames, 2 seeds, 15k steps: 37 min measured)
	$(PY) -m experiments.reproduce --scale small

reproduce-smoke: $(STAMP)  ## every step of the study on 1,000 frames and 512 PPO steps (minutes; measures nothing)
	$(PY) -m experiments.reproduce --scale smoke

results: $(STAMP)  ## rewrite the tables and plots in docs/results.md from runs/ and reports/
	$(PY) -m experiments.report runs --analyses reports --out docs/results.md
