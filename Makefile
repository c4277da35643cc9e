# One command each: set up, run the main job, test, lint. Each target installs what it needs first.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup run test test-e2e test-ray lint bench agent-clis agent-sandbox lock

# Every package at the release constraints.txt pins (the whole resolved stack), so installs agree.
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip -c constraints.txt
	$(BIN)/pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

# Re-resolve the whole stack (every extra) in a scratch venv and pin it in constraints.txt; run it after
# changing a dependency in pyproject.toml, and commit both files.
lock:
	$(PYTHON) scripts/lock.py

setup: $(STAMP)

# A whole search on Reacher with the offline proposer: 4 rounds of 2 candidates, 2 explore then 2 exploit.
run: $(STAMP)
	$(BIN)/arbo run --task reacher --agent scripted --profile standard --budget 8 --n-max 2 --n0 2

test: $(STAMP)
	$(BIN)/python -m pytest

# The end-to-end checks the default run leaves out for time (whole searches, agent sessions, the
# experiment killed and resumed, the hostile agents): a minute or more each. CI runs them.
test-e2e: $(STAMP)
	$(BIN)/python -m pytest -m e2e

# The Ray executor on a real two-node loopback cluster, at the pinned Ray (needs root; ~5 min on 2 free cores, 8 at load 5).
test-ray: $(STAMP)
	$(BIN)/pip install --quiet -c constraints.txt -e ".[dev,ray]"
	$(BIN)/python -m pytest -m ray

# The agent CLIs `arbo run --agent claude|codex|gemini` launches, at the versions the launchers were
# checked against, into .tools/ (the tests that start them look there and on PATH, and skip without them).
AGENT_CLIS := @anthropic-ai/claude-code@2.1.346 @openai/codex@0.171.0 @google/gemini-cli@0.61.0
agent-clis:
	npm install --silent --no-audit --no-fund --prefix .tools $(AGENT_CLIS)

# The agent sandbox: `arbo run` isolates every agent run with bubblewrap (bwrap), a system package. As
# root this installs it (Debian/Ubuntu); otherwise run `sudo apt-get install bubblewrap` (Fedora: dnf).
agent-sandbox:
	command -v bwrap >/dev/null || { apt-get update -qq && apt-get install -y -qq bubblewrap; }

lint: $(STAMP)
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/pip install --quiet -c constraints.txt -e ".[dev,bench]"
	$(BIN)/python benchmarks/oracle_overhead.py
	$(BIN)/python benchmarks/server_latency.py
	$(BIN)/python benchmarks/cold_start.py
	$(BIN)/python benchmarks/rerun_overhead.py
	$(BIN)/python benchmarks/search_deadline.py
	$(BIN)/python benchmarks/agent_sandbox.py
