# Two commands on a fresh machine: `make run` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: run test lint typecheck unit fuzz bench clean browser

# The core install is what `fsw run` needs; `.[dev]` adds the report, live and cluster extras and the test
# tools. constraints.txt pins every package to the versions CI tests.
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/fsw run --scenario default

test: lint typecheck browser unit

# Debian's chromium for the report's browser tests, which fail without it (FSW_ALLOW_NO_BROWSER=1 skips them).
browser:
	@command -v chromium >/dev/null 2>&1 || (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) || [ -n "$$FSW_ALLOW_NO_BROWSER" ] || (echo 'chromium could not be installed: the browser tests would fail (FSW_ALLOW_NO_BROWSER=1 skips them)'; exit 1)

lint: $(STAMP)
	$(BIN)/ruff check .

typecheck: $(STAMP)
	$(BIN)/mypy

unit: $(STAMP)
	$(BIN)/pytest

# The 2,000-example hypothesis suites of the codec, the MCAP reader and the loaders (about 70 s).
fuzz: $(STAMP)
	$(BIN)/pytest -m fuzz

# Every benchmark runs, even after one fails; the failed ones are named at the end and make exits 1.
bench: $(STAMP)
	@failed=""; for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || failed="$$failed $$b"; done; \
	if [ -n "$$failed" ]; then echo "benchmarks that failed:$$failed"; exit 1; fi

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache runs
