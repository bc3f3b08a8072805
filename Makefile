# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,bench]'
# the warm-up compiles and caches every numba kernel, so the first run is as fast as the second
	$(BIN)/python -m v2imap._compile || echo "kernel warm-up incomplete: kernels compile on first use"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/v2imap demo -o demo_out --force

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

# each bench writes its section of docs/benchmarks.md (machine, date, command); V2IMAP_BENCH_REPORT=0 skips that
bench: $(STAMP)
	for b in bench/bench_*.py; do $(BIN)/python $$b || exit 1; done
	@echo "figures written to docs/benchmarks.md"

lint: $(STAMP)
	$(BIN)/ruff check v2imap tests bench examples training

clean:
	rm -rf $(VENV) demo_out .pytest_cache
