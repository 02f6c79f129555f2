# The two commands of the README: `make train` and `make test`. Both create .venv on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# the CPU wheel of torch: an unpinned torch pulls a multi-GB CUDA build
TORCH_PIN ?= torch==2.13.0

.PHONY: train test fuzz lint type format clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install "$(TORCH_PIN)"

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/pip install "$(TORCH_PIN)" -e ".[box2d]"
	touch $@

$(VENV)/.installed-test: $(VENV)/.installed pyproject.toml
	$(BIN)/pip install "$(TORCH_PIN)" -e ".[test,box2d,ray,postgres]"
	touch $@

train: $(VENV)/.installed
	$(BIN)/sb3-course train --algo reinforce --env CartPole-v1 --seed 0 --eval-freq 10000 --eval-episodes 10 -f logs
	$(BIN)/sb3-course enjoy --algo reinforce --env CartPole-v1 -f logs --no-render --deterministic -n 5000

# the whole check: lint, format, types, then the suite (CI runs exactly this)
test: lint type
	$(BIN)/python -m pytest -n 2 tests

# the property-based tests with many more generated examples (Hypothesis profile `fuzz`, see tests/conftest.py)
fuzz: $(VENV)/.installed-test
	HYPOTHESIS_PROFILE=fuzz $(BIN)/python -m pytest -n 2 -m hypothesis tests --hypothesis-show-statistics

lint: $(VENV)/.installed-test
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

type: $(VENV)/.installed-test
	$(BIN)/mypy

format: $(VENV)/.installed-test
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) logs build *.egg-info
