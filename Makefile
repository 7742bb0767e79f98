# sbw-eval: two commands do everything on a fresh machine with Python 3.11.
#   make demo   creates .venv, installs the project and runs the main job
#   make test   creates .venv, installs the project and runs lint, the format check, types, tests
#               and the docs build
#   make test-fast  the tests not marked slow (1,515 of 2,005), and nothing else (no ruff, no mypy,
#               no docs build), in FAST_WORKERS processes (pytest-xdist; default 2, FAST_WORKERS=0
#               runs them in this process); figures from a fresh clone in docs/testing.md
#   make format rewrites the tree with ruff format (make test checks it: ruff format --check)
#   make docs   builds the documentation site into site/ (results pages from $(DEMO_OUT))
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_OUT ?= demo_out
FAST_WORKERS ?= 2

.PHONY: demo test test-fast format venv lint docs clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/sbw-eval demo --out $(DEMO_OUT)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

docs: $(STAMP)
	DEMO_OUT=$(DEMO_OUT) NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/python -m pytest
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir build/site-check

test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -n $(FAST_WORKERS)

format: $(STAMP)
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) $(DEMO_OUT) build site *.egg-info
