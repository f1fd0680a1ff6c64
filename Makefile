# pbsm: make reproduce | make test | make docs | make browser-check | make lab | make codegen
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
NBVAL := --nbval --nbval-current-env

.PHONY: install lock test lint pytest reproduce codegen lab notebooks bench clean browser-check chromium docs

install: $(STAMP)

# the pinned environment (requirements.lock) for the tests, the notebooks and CI; pyproject.toml keeps
# the compatible ranges for those who use pbsm as a library
$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps -e '.[dev]'
	touch $(STAMP)

# refresh the pins after a change of the dependencies in pyproject.toml (or to take newer releases);
# requirements-docs.lock pins the docs extra with every package it shares with requirements.lock at the
# same version (-c), so `make docs` adds the documentation tools to the test environment, changing nothing
lock: $(STAMP)
	$(BIN)/python -m pip install --quiet uv
	$(BIN)/uv pip compile pyproject.toml --extra dev --python-version 3.11 --no-header --quiet -o requirements.lock
	$(BIN)/uv pip compile pyproject.toml --extra docs --python-version 3.11 --no-header --quiet \
		-c requirements.lock -o requirements-docs.lock

# ruff, the layers (import-linter) and the types of the public API (mypy: [tool.mypy] in pyproject.toml)
lint: $(STAMP)
	$(BIN)/ruff check pbsm tests notebooks tools docs
	$(BIN)/ruff format --check pbsm tests tools docs
	$(BIN)/lint-imports
	$(BIN)/mypy

# the tests and notebooks on WORKERS processes (pytest-xdist); a notebook's cells stay together on one
# worker (--dist loadfile), in order, in one kernel
WORKERS ?= 2
pytest: $(STAMP)
	$(BIN)/pytest tests notebooks $(NBVAL) -n $(WORKERS) --dist loadfile

test: lint pytest

codegen: $(STAMP)
	$(BIN)/pbsm codegen

reproduce: codegen
	$(BIN)/pbsm reproduce --out results

lab: $(STAMP)
	$(BIN)/jupyter lab notebooks

# the notebooks in the real JupyterLab UI, in headless Chromium driven by Playwright (tools/browser_check.py):
# every notebook listed, 05 rendered from its stored outputs with its figures and no error output, the
# files unchanged; screenshot in results/browser-05.png. Then the documentation site that `make docs` built
# (run it first; CI does): its index and 05's page served from a loopback port, every request answered (no
# 404), every image loaded, every link into the site answering; screenshots results/site-*.png.
# Playwright's Python package goes into the venv (not a dependency of pbsm); the browser is Debian's
# chromium (Playwright's own download is not used).
# BROWSER_CHECK_ARGS passes options (tools/browser_check.py --help), e.g. --notebooks DIR or --open NB.
PLAYWRIGHT_VERSION := 1.66.0
CHROMIUM := /usr/bin/chromium
BROWSER_CHECK_ARGS ?=

browser-check: $(STAMP)
	@test -x $(CHROMIUM) || $(MAKE) --no-print-directory chromium
	@$(BIN)/python -c "import importlib.metadata as m, sys; sys.exit(m.version('playwright') != '$(PLAYWRIGHT_VERSION)')" \
		2>/dev/null || $(BIN)/python -m pip install --quiet playwright==$(PLAYWRIGHT_VERSION)
	$(BIN)/python tools/browser_check.py --chromium $(CHROMIUM) --site $(DOCS_OUT)/html $(BROWSER_CHECK_ARGS)

# Debian's chromium, as root or with sudo (the package lists refreshed only if the install fails)
chromium:
	@if [ "$$(id -u)" = 0 ]; then su=; elif command -v sudo >/dev/null; then su="sudo -n"; \
	else echo "browser-check: FAILED: $(CHROMIUM) is missing and apt-get needs root: apt-get install chromium" >&2; exit 1; fi; \
	apt="$$su env DEBIAN_FRONTEND=noninteractive apt-get -q -y"; \
	echo "installing Debian's chromium"; \
	$$apt install --no-install-recommends chromium >/dev/null 2>&1 \
	|| { $$apt update >/dev/null && $$apt install --no-install-recommends chromium >/dev/null; } \
	|| { echo "browser-check: FAILED: apt-get install chromium failed" >&2; exit 1; }; \
	test -x $(CHROMIUM) || { echo "browser-check: FAILED: no $(CHROMIUM) after apt-get install chromium" >&2; exit 1; }

# re-run every notebook in place, storing its outputs (after a model change)
notebooks: $(STAMP)
	$(BIN)/jupyter nbconvert --to notebook --execute --inplace notebooks/*.ipynb

# the documentation site in docs/_build/html (open docs/_build/html/index.html): Sphinx over docs/ and the
# notebooks' stored outputs (never re-executed), the API reference of pbsm.__all__, the CLI from its parser.
# Any warning fails it (-W, --keep-going to list them all; -n: every cross-reference must resolve), read
# afresh each time (-E: a warning of an unchanged page is not hidden by the cache); built aside and moved
# into place, so the site is complete or absent.
DOCS_STAMP := $(VENV)/.installed-docs
DOCS_OUT := docs/_build

$(DOCS_STAMP): $(STAMP) requirements-docs.lock
	$(BIN)/python -m pip install --quiet -r requirements-docs.lock
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	rm -rf $(DOCS_OUT)/html.new
	$(BIN)/sphinx-build -W --keep-going -n -E -q -c docs -d $(DOCS_OUT)/doctrees -b html . $(DOCS_OUT)/html.new \
		|| { rm -rf $(DOCS_OUT)/html.new; exit 1; }
	rm -rf $(DOCS_OUT)/html && mv $(DOCS_OUT)/html.new $(DOCS_OUT)/html
	@echo "docs: $(DOCS_OUT)/html/index.html"

clean:
	rm -rf results .pytest_cache docs/_build docs/generated

bench: $(STAMP)
	$(BIN)/pbsm bench
