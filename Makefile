# Two set-up commands on a fresh machine: `make serve` (install, then serve the studio on a generated
# sample demonstration) and `make test` (install, then run every test, browser tests included).
VENV ?= .venv
PYTHON ?= python3
STAMP := $(VENV)/.installed-$(shell cat pyproject.toml constraints.txt | cksum | cut -d' ' -f1)
export MUJOCO_GL ?= egl

.PHONY: install serve test bench browser lint

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q -c constraints.txt -e '.[test]'
	rm -f $(VENV)/.installed-*; touch $@

# MediaPipe Hands' models (palm + landmarks, Apache-2.0) from the pinned wheel, sha256-verified; a no-op when present.
install: $(STAMP)
	$(VENV)/bin/python tools/fetch_models.py

# Debian's Chromium for the browser tests (Playwright's own browser download is not used).
browser:
	@command -v chromium >/dev/null 2>&1 || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }

serve: install
	$(VENV)/bin/studio serve

# ruff (pyflakes, bugbear, complexity) and mypy, configured in pyproject.toml; `make test` runs it first
lint: install
	$(VENV)/bin/ruff check studio app benchmarks tests examples
	$(VENV)/bin/mypy

test: install browser lint
	$(VENV)/bin/python tests/run_suite.py

bench: install
	$(VENV)/bin/studio bench synth
