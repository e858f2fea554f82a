# Set up a virtual environment in .venv and run the project.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup run test test-slow lint clean

$(BIN)/vtt: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $(BIN)/vtt

setup: $(BIN)/vtt

run: setup
	$(BIN)/vtt local

test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

test-slow: setup
	$(BIN)/python -m pytest -m slow

lint: setup
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
