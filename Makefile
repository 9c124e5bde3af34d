# Two entry points for a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
EXTRAS ?= test,dask,torch

.PHONY: setup demo test wheel-check clean

$(BIN)/.installed: pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[$(EXTRAS)]'
	@touch $@

setup: $(BIN)/.installed
	@scripts/install-llvm.sh

demo: setup
	$(BIN)/datagen build --scenes 8 --size 256 --out out/demo
	$(BIN)/datagen verify out/demo

test: setup
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

clean:
	rm -rf out .pytest_cache

wheel-check:
	scripts/wheel-check.sh
