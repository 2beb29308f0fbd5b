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
