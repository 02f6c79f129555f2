# The two commands of the README: `make train` and `make test`. Both create .venv on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# the CPU wheel of torch: an unpinned torch pulls a multi-GB CUDA build
TORCH_PIN ?= torch==2.13.0

.PHONY: train test docs chromium fuzz lint type format clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install "$(TORCH_PIN)"

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/pip install "$(TORCH_PIN)" -e ".[box2d]"
	touch $@

$(VENV)/.installed-test: $(VENV)/.installed pyproject.toml
	$(BIN)/pip install "$(TORCH_PIN)" -e ".[test,docs,box2d,ray,postgres]"
	touch $@

train: $(VENV)/.installed
	$(BIN)/sb3-course train --algo reinforce --env CartPole-v1 --seed 0 --eval-freq 10000 --eval-episodes 10 -f logs
	$(BIN)/sb3-course enjoy --algo reinforce --env CartPole-v1 -f logs --no-render --deterministic -n 5000

# the whole check: lint, format, types, the docs site, then the suite (CI runs exactly this); tests/test_docs.py
# opens the site just built in headless Chromium
test: lint type docs chromium
	SB3_COURSE_DOCS_HTML=docs/_build/html $(BIN)/python -m pytest -n 2 --durations=20 tests

# the docs site (docs/conf.py) into docs/_build/html, nitpicky with warnings as errors (an internal reference that
# does not resolve fails it), then the link check of its internal links (external ones are not checked: no network)
# (from scratch: viewcode keeps a source page older than its module, though the objects documented changed)
docs: $(VENV)/.installed-test
	rm -rf docs/_build
	$(BIN)/sphinx-build -W --keep-going -n -b html -d docs/_build/doctrees docs docs/_build/html
	$(BIN)/sphinx-build -W --keep-going -n -b linkcheck -d docs/_build/doctrees docs docs/_build/linkcheck

# headless Chromium for tests/test_docs.py, from Debian's packages (CI runs as root)
chromium:
	command -v chromium >/dev/null || (apt-get update && apt-get install -y chromium)

# the property-based tests with many more generated examples (Hypothesis profile `fuzz`, see tests/conftest.py)
fuzz: $(VENV)/.installed-test
	HYPOTHESIS_PROFILE=fuzz $(BIN)/python -m pytest -n 2 -m hypothesis tests --hypothesis-show-statistics

lint: $(VENV)/.installed-test
	$(BIN)/ruff check --no-cache .
	$(BIN)/ruff format --no-cache --check .

type: $(VENV)/.installed-test
	$(BIN)/mypy

format: $(VENV)/.installed-test
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) logs build *.egg-info docs/_build
