# emomorph developer commands. `make test` is what CI runs.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
APT_PACKAGES := mosquitto mosquitto-clients chromium libegl1 libegl-mesa0 libgl1-mesa-dri ffmpeg docker-compose espeak-ng wamerican

.PHONY: setup test lint typecheck pytest demo bench schemas lock clean

# Idempotent: each step runs only when its inputs changed.
setup: .stamp-apt $(VENV)/.stamp-py viewer/node_modules/.package-lock.json

.stamp-apt:
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	  if [ -n "$$missing" ]; then echo "setup: apt-get install$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing >/dev/null; \
	  else echo "setup: system packages present ($(APT_PACKAGES))"; fi; \
	else echo "setup: not root or not Debian; install yourself if missing: $(APT_PACKAGES)"; fi
	@touch $@

$(VENV)/.stamp-py: pyproject.toml constraints.txt
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e ".[dev]"
	@touch $@

viewer/node_modules/.package-lock.json: viewer/package.json viewer/package-lock.json
	cd viewer && npm ci --no-audit --no-fund --loglevel=error
	@touch $@

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check schemas predictor morph_gpu agent_bridge tests bench

typecheck: setup
	$(BIN)/mypy

pytest: setup
	$(BIN)/python -m pytest -m "not slow" -q

test: lint typecheck pytest

demo: setup
	$(BIN)/emomorph demo

# The bench extra (openSMILE, a benchmark peer) on top of setup; pinned in constraints.txt's
# last section.
$(VENV)/.stamp-bench: $(VENV)/.stamp-py
	$(BIN)/python -m pip install -q -c constraints.txt -e ".[dev,bench]"
	# pylipsync declares numpy<2.4 against our pin; it runs on ours (bench/bench_lipsync.py).
	$(BIN)/python -m pip install -q --no-deps -c constraints.txt pylipsync
	@touch $@

# The long variants of the tests (soaks, load, heavy browser and corpus runs), then the benchmarks.
bench: setup $(VENV)/.stamp-bench
	$(BIN)/python -m pytest -m slow -q
	$(BIN)/python -m bench

# Regenerate docs/asyncapi.yaml and docs/schemas/*.json from the schemas package.
schemas: setup
	$(BIN)/python -m schemas.export docs

# Re-resolve every pin from the pyproject.toml ranges in a scratch venv: first what the product
# and its tests need, then what the bench extra adds on top (its own section).
LOCK := .lock-venv
lock:
	rm -rf $(LOCK) && $(PY) -m venv $(LOCK)
	$(LOCK)/bin/python -m pip install -q --upgrade pip
	$(LOCK)/bin/python -m pip install -q -e ".[dev]"
	$(LOCK)/bin/python -m pip freeze --exclude-editable | LC_ALL=C sort -f > $(LOCK)/dev.txt
	$(LOCK)/bin/python -m pip install -q -e ".[dev,bench]"
	$(LOCK)/bin/python -m pip install -q --no-deps pylipsync
	$(LOCK)/bin/python -m pip freeze --exclude-editable | LC_ALL=C sort -f > $(LOCK)/all.txt
	{ echo '# Exact versions for a reproducible install: pip install -c constraints.txt -e ".[dev]"'; \
	  echo '# Regenerate after changing pyproject.toml ranges: make lock (it rewrites both sections).'; \
	  echo '# --- the product and its tests: `make setup` installs these (".[dev]") ---'; \
	  cat $(LOCK)/dev.txt; \
	  echo '# --- bench extra only: `make bench` adds these (".[bench]": openSMILE, librosa and pylipsync, ---'; \
	  echo '# --- benchmark peers never imported by emomorph, and what they pull in) ---'; \
	  grep -vxFf $(LOCK)/dev.txt $(LOCK)/all.txt; } > constraints.txt
	rm -rf $(LOCK)

clean:
	rm -rf $(VENV) .stamp-apt viewer/node_modules .mypy_cache .ruff_cache $(LOCK)
