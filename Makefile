# The two commands a new user needs: `make demo` and `make test`.
# Both create the virtual environment on first use, so a fresh clone needs nothing else (tmux for
# the terminal tests, README.md).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	rm -f $(VENV)/.installed-*
	touch $@

# On a terminal: the app on the simulated robot and camera. Without one (a pipe, CI): the same
# simulated experiment headless, with the result table.
demo: $(STAMP)
	$(BIN)/labtool tui --demo

# Three workers on two cores: the terminal, pty and socket tests wait on a real clock part of the
# time, and a third worker fills it; worksteal keeps the long app tests from ending the run alone.
# On the 2-core machine of 2026-12-25, quiet: 1175 tests in 160 s of wall time, 274 s of CPU; a
# fresh clone's CI run 171 s, 205 s with the virtual environment's build (-n 4: 154 s, not taken).
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest -q -n 3 --dist worksteal

bench: $(STAMP)
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
