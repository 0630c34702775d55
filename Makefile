# Every target installs the project into .venv from the lock file on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install test lint sweep quick figures bench clean

install: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/pip install --quiet --disable-pip-version-check --no-deps -e .
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

sweep: $(STAMP)
	$(BIN)/python -m carryjax.sweep sweeps/paper.toml
	$(BIN)/python -m carryjax.figures runs/paper

quick: $(STAMP)
	$(BIN)/python -m carryjax.sweep sweeps/quick.toml
	$(BIN)/python -m carryjax.figures runs/quick --out figures/quick

figures: $(STAMP)
	$(BIN)/python -m carryjax.figures runs/paper

clean:
	rm -rf $(VENV) runs .pytest_cache
