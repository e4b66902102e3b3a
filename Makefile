# The two commands of the README:
#   make demo  — set up .venv and run the whole pipeline DAG on the embedded default data
#   make test  — set up .venv and run the test suite (what .ci/run calls)
#   make pretrained — train the shipped weights from nothing (flows/pretrained.py)
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out/demo
STAMP  := $(VENV)/.installed

.PHONY: setup demo test bench pretrained clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m flows.demo --out $(OUT)

# the shipped weights (archcomplete/pretrained/), trained from nothing: ~2.5 h on 2 idle cores
pretrained: $(STAMP)
	$(BIN)/python -m flows.pretrained --out out/pretrained

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_voxelize.py

clean:
	rm -rf $(VENV) out .pytest_cache
