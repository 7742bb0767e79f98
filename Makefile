# sbw-eval: two commands do everything on a fresh machine with Python 3.11.
#   make demo   creates .venv, installs the project and runs the main job
#   make test   creates .venv, installs the project and runs lint, the format check, types, tests
#               and the docs build
#   make test-fast  the tests not marked slow (1,317 of 1,797), and nothing else (no ruff, no mypy,
#               no docs build); on 2 cores about 91 s wall from a fresh clone (numba compiles the
#               serial kernel and the env glue: about 46 s of it), 45 s warm (docs/testing.md)
#   make format rewrites the tree with ruff format (make test checks it: ruff format --check)
#   make docs   builds the documentation site into site/ (results pages from $(DEMO_OUT))
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_OUT ?= demo_out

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
	$(BIN)/python -m pytest -m "not slow"

format: $(STAMP)
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) $(DEMO_OUT) build site *.egg-info
