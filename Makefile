# gimbalgen: `make run` (install, simulate the paper scenario, write the report) and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
OUT    ?= out/paper

.PHONY: install run test bench generate check clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $@

install: $(BIN)/.installed

run: install
	$(BIN)/gimbalgen generate
	$(BIN)/gimbalgen simulate --scenario paper --out $(OUT)
	@echo "report: $(OUT)/report.md"

test: install
	$(BIN)/python -m pytest -q

generate: install
	$(BIN)/gimbalgen generate

check: install
	$(BIN)/gimbalgen generate --check

bench: install
	$(BIN)/gimbalgen bench

clean:
	rm -rf out build .pytest_cache
