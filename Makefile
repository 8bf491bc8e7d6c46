# The README's commands. Each creates .venv and installs what it needs on a fresh machine.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: demo test lint bench venv system-deps clean

# uv installs the ~110 packages in ~10 s where pip took ~60 s of a clean clone's `make test`.
# pip stays in the venv: it is what a lab PC installs the agent with (tests/test_agent_install.py).
# --compile-bytecode, as pip does by default: where PYTHONDONTWRITEBYTECODE is set (this
# machine's CI sets it) nothing is ever cached, and every server, simulator and agent process
# the suite starts compiled its imports afresh (a `wimucal serve` start took 4.1-4.8 CPU-s, now 2.3).
$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q uv
	$(BIN)/uv pip install -q --python $(BIN)/python --compile-bytecode -e '.[test]'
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

# Our own code is compiled too (under a second; only what changed since): ~0.3 CPU-s more off
# each process the suite starts, with PYTHONDONTWRITEBYTECODE set or not.
test: $(STAMP) system-deps lint
	$(BIN)/python -m compileall -q app agent tests bench migrations
	$(BIN)/python -m pytest -q

bench: $(STAMP) system-deps
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) artifacts bench/results
