# Set-up and checks. Every target creates (or reuses) .venv and installs the project
# into it, so a fresh machine with python3 (3.11 or 3.12) needs nothing else.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo test lint bench clean

# pip's own output for the project's install: a line a package (Collecting / Downloading /
# already satisfied) and its download bars on a terminal (pip draws none into a CI log),
# so the minute or two of a fresh install is not silent; the pip upgrade stays quiet.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --progress-bar on -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/hpfc demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# pytest exits 5 when it collected no test: that is a failure here, not a pass.
test: lint
	@$(BIN)/python -m pytest; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

bench: $(STAMP)
	$(BIN)/python tools/bench_controller.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis

# Mutation testing with mutmut (docs/mutation.md), module by module against the fast
# in-process tests, each module within a time budget. E.g.
#   make mutation MUTATION_ARGS="--module supervisor --module control/pfc --budget 900"
MUTATION_ARGS ?= --budget 600
.PHONY: mutation
mutation: $(STAMP)
	$(BIN)/python tools/mutation.py $(MUTATION_ARGS)
