# The README's commands. Each creates .venv and installs what it needs on a fresh machine.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: demo test lint bench venv system-deps clean

# uv installs the ~110 packages in ~10 s where pip took ~60 s of a clean clone's `make test`.
# pip stays in the venv: it is what a lab PC installs the agent with (tests/test_agent_install.py).
$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q uv
	$(BIN)/uv pip install -q --python $(BIN)/python -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# Debian's Chromium for the browser tests and the server's PDF certificates (never a browser a
# tool downloads), poppler-utils' pdftotext to read those PDFs back in the tests, and a
# running PostgreSQL for the database tests.
system-deps:
	@command -v chromium >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq chromium >/dev/null)
	@command -v pdftotext >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq poppler-utils >/dev/null)
	@pg_isready -q -h 127.0.0.1 -p 5432 || pg_ctlcluster --skip-systemctl-redirect $$(ls /etc/postgresql) main start

demo: $(STAMP)
	$(BIN)/wimucal demo

# The architecture's import rules (pyproject.toml [tool.importlinter]), then lint and types.
lint: $(STAMP)
	$(BIN)/lint-imports
	$(BIN)/ruff check .
	$(BIN)/mypy

test: $(STAMP) system-deps lint
	$(BIN)/python -m pytest -q

bench: $(STAMP) system-deps
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) artifacts bench/results
