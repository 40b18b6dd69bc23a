# Two commands are all a fresh clone needs:  `make demo`  and  `make test`.
# Each (re)creates the virtual environment in .venv when pyproject.toml is newer than it.
PYTHON ?= $(shell for p in python3.13 python3.12 python3.11 python3; do \
	command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(sys.version_info < (3, 11))' && { echo $$p; break; }; done)
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo sim test lint bench sitl clean

$(STAMP): pyproject.toml
	@test -n "$(PYTHON)" || { echo "error: Python >= 3.11 not found (set PYTHON=/path/to/python3.11)"; exit 1; }
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/companion demo

sim: $(STAMP)
	$(BIN)/companion sim --out runs/sim

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check companion sitl bench tests
	$(BIN)/mypy companion sitl

bench: $(STAMP)
	$(BIN)/python -m bench core

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
