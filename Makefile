# The two commands of the README: `make run` and `make test`.
# Both create .venv when it is missing and (re)install the project when pyproject.toml changed. Every stage runs
# through bin/stage, which finds this .venv itself, so `.venv/bin/dvc …` works from any shell, activated or not.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# every package's version: the pipeline's outputs depend on them
LOCK := requirements.lock
export PATH := $(abspath $(BIN)):$(PATH)
export MLFLOW_DISABLE_TELEMETRY := true
export DO_NOT_TRACK := true

.PHONY: run test lint install bench clean-venv lock

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml $(LOCK) | $(BIN)/python
	$(BIN)/python -m pip install --quiet -c $(LOCK) -e ".[dev]"
	touch $(STAMP)

# Resolve the newest versions pyproject.toml allows in a throw-away environment and write them to the lock. The
# pipeline's numbers move with them: rerun `make run` (or benchmarks/pipeline.sh) and commit dvc.lock beside it.
lock:
	rm -rf .venv-lock && $(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet --upgrade pip
	.venv-lock/bin/python -m pip install --quiet -e ".[dev,runner,team]"
	{ sed -n '1,3p' $(LOCK); echo "# Resolved $$(date -u +%Y-%m-%d) for CPython 3.11 on $$(uname -m) Linux."; \
	  .venv-lock/bin/python -m pip freeze --exclude-editable; } > $(LOCK).new
	mv $(LOCK).new $(LOCK) && rm -rf .venv-lock

install: $(STAMP)

run: $(STAMP)
	$(BIN)/dvc repro
	@echo
	@echo "Done. Next:"
	@echo "  $(BIN)/dvc metrics show                                   # the headline numbers per material"
	@echo "  $(BIN)/dvc plots show                                     # the figures, in dvc_plots/index.html"
	@echo "  $(BIN)/mlflow ui --backend-store-uri sqlite:///mlflow.db  # runs and registry: http://127.0.0.1:5000"
	@for m in nylon nitinol; do \
	    if [ -f models/deployed/$$m/runner.py ]; then \
	        echo "  $(BIN)/python models/deployed/$$m/runner.py --driver dry-run --targets MM:S,MM:S   # $$m (deploy printed an example above)"; \
	    else \
	        echo "  $$m: not deployed, the evaluation gate refused it (see models/deployed/$$m/bundle.json)"; \
	    fi; \
	done

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadgroup

lint: $(STAMP)
	$(BIN)/ruff check pipeline tests benchmarks
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python benchmarks/acquire.py

clean-venv:
	rm -rf $(VENV)
