# The two commands of the README:
#   make demo  — set up .venv and run the whole pipeline DAG on the embedded default data
#   make test  — set up .venv and run the test suite (what .ci/run calls, then make lint)
# and beside them:
#   make test-fast — the suite without the tests marked slow (the edit loop: a few minutes)
#   make lint  — ruff and the type checker (mypy, held to .ci/mypy-baseline.txt)
#   make pretrained — train the shipped weights from nothing (flows/pretrained.py)
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out/demo
STAMP  := $(VENV)/.installed

.PHONY: setup demo test test-fast lint bench pretrained clean browser

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m flows.demo --out $(OUT)

# the shipped weights (archcomplete/pretrained/), trained from nothing: ~3 h on 2 idle cores
# (VQGAN 2.3 h then GPT 0.6 h beside the three levels' 2.6 h; wall times on the model cards)
pretrained: $(STAMP)
	$(BIN)/python -m flows.pretrained --out out/pretrained

# the 15 slowest tests are printed, so the next slowdown is seen where it happens; whole modules
# go to a worker (--dist loadscope: their fixtures are made once), the slow ones first
test: $(STAMP) browser
	$(BIN)/python -m pytest -q -n 2 --dist loadscope --durations=15 tests

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q --durations=10 -m "not slow" tests

lint: $(STAMP)
	$(BIN)/ruff check archcomplete flows tests benchmarks
	$(BIN)/python .ci/typecheck.py

# tests/test_viewer.py drives Debian's Chromium headless: install it when it is missing and apt
# is usable (root, or sudo without a password); otherwise that test skips and says why
browser:
	@command -v chromium >/dev/null 2>&1 || [ -x /usr/bin/chromium ] || { \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; elif sudo -n true 2>/dev/null; then SUDO="sudo -n"; else SUDO=none; fi; \
	  if [ "$$SUDO" = none ] || ! command -v apt-get >/dev/null 2>&1; then \
	    echo "chromium is missing and apt is not usable here: the browser test will skip"; exit 0; fi; \
	  echo "installing Debian's chromium for the browser test"; \
	  export DEBIAN_FRONTEND=noninteractive; \
	  $$SUDO apt-get install -y -qq chromium >/dev/null 2>&1 || \
	  { $$SUDO apt-get update -qq >/dev/null 2>&1 && $$SUDO apt-get install -y -qq chromium >/dev/null 2>&1; } || \
	  echo "could not install chromium: the browser test will skip"; }

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_voxelize.py

clean:
	rm -rf $(VENV) out .pytest_cache
