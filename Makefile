# Two commands are all a fresh clone needs:  `make demo`  and  `make test`.
# Each (re)creates the virtual environment in .venv when pyproject.toml is newer than it.
# `make install` is the runtime install of a companion computer (no test or lint tools).
PYTHON ?= $(shell for p in python3.13 python3.12 python3.11 python3.10 python3; do \
	command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null && { echo $$p; break; }; done)
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo sim test quick lint docs bench sitl clean install

$(BIN)/python:
	@test -n "$(PYTHON)" || { echo "error: Python >= 3.10 not found (set PYTHON=/path/to/python3)"; exit 1; }
	$(PYTHON) -m venv $(VENV)

# The development install: editable, with the test and lint tools.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

# The runtime install (what `pip install .` installs): the companion and the SITL, no dev tools.
# VENV=/opt/companion installs elsewhere. The next `make test` puts the development install back.
install: | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet .
	@rm -f $(STAMP)
	@$(BIN)/companion --version

demo: $(STAMP)
	$(BIN)/companion demo

sim: $(STAMP)
	$(BIN)/companion sim --out runs/sim

# The tests in three parts, all of which run (the exit status is the first failure's): the unit
# tests two at a time; the integration tests but the `solo` ones six at a time, each
# pytest-xdist worker on a CPU and ports of its own (tests/conftest.py, tests/workers.py; work
# stealing evens out the long flights; a 3-drone flight takes about a quarter of a core); then
# the `solo` ones one at a time (ten drones at once, or six on a lossy network).
test: $(STAMP)
	@status=0; \
	$(BIN)/python -m pytest -n 2 -m "not integration" || status=$$?; \
	$(BIN)/python -m pytest -n 6 --dist worksteal -m "integration and not solo and not field_wind" || status=$$?; \
	$(BIN)/python -m pytest -m "solo and not field_wind" || status=$$?; \
	exit $$status

# The unit tests alone (no sockets, no SITL): the quick loop while working.
quick: $(STAMP)
	$(BIN)/python -m pytest -n 2 -m "not integration"

# The docs site (docs/, mkdocs.yml) into site/; --strict: a broken link or a page missing from
# the nav fails.
docs: $(STAMP)
	$(BIN)/mkdocs build --strict --quiet

lint: $(STAMP)
	$(BIN)/ruff check companion sitl bench tests
	$(BIN)/mypy companion sitl
	$(BIN)/mypy --python-version 3.10 companion sitl

bench: $(STAMP)
	$(BIN)/python -m bench core

clean:
	rm -rf $(VENV) runs site .pytest_cache .mypy_cache .ruff_cache
