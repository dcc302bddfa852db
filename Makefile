# Two set-up commands: `make demo` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test lint clean

$(BIN)/smallobstacle: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip >/dev/null
	$(BIN)/pip install -e '.[dev]'
	touch $@

demo: $(BIN)/smallobstacle
	$(BIN)/smallobstacle demo --out demo_out

test: $(BIN)/smallobstacle
	$(BIN)/python -m pytest

lint: $(BIN)/smallobstacle
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) demo_out .pytest_cache
