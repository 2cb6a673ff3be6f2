# mitas — `make demo` runs the main job on the simulated rig, `make test` runs every check.
# Both create .venv and install what they need on first use.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= runs/demo
STAMP  := $(VENV)/.mitas-installed

.PHONY: demo test lint install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

install: $(STAMP)

tests/js/node_modules/.package-lock.json: tests/js/package-lock.json
	npm ci --prefix tests/js --no-audit --no-fund --loglevel=error

demo: $(STAMP)
	$(BIN)/mitas demo --out $(OUT) --overwrite

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy mitas_data mitas_cli

test: $(STAMP) tests/js/node_modules/.package-lock.json lint
	$(BIN)/pytest -q

clean:
	rm -rf $(VENV) runs tests/js/node_modules
