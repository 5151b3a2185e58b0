# Quick start: `make demo` and `make test` work on a fresh clone (they create .venv themselves).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
DEMO_OUT ?= demo-out
# test processes (pytest-xdist): one per core; a test module stays in one process
TEST_JOBS ?= auto
# bytecode caches are written even where the environment turns them off: every test
# process and every CLI child it starts would otherwise compile the package again
PYTEST := PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest -n $(TEST_JOBS) --dist loadfile

.PHONY: install dev demo test test-fast fuzz lint bench docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev,onnx,tflite,fast,loop,appearance,rosbag,dask]'
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed

dev: $(VENV)/.installed-dev

demo: install
	$(BIN)/semloc demo --out $(DEMO_OUT)

test: dev
	$(BIN)/ruff check .
	$(PYTEST)

# the options reference, written from the commands (a test checks it is current)
docs: install
	$(BIN)/python -m semloc.cli.reference > docs/options.md.tmp && mv docs/options.md.tmp docs/options.md

test-fast: dev
	$(BIN)/ruff check .
	$(PYTEST) -m 'not slow'

# the hostile-input suite with more cases per reader (make test runs it with fewer)
FUZZ_EXAMPLES ?= 1000
fuzz: dev
	SEMLOC_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(PYTEST) tests/fuzz

lint: dev
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: install
	$(BIN)/semloc bench describe
	$(BIN)/semloc bench query

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
