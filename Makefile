# mapqual set-up, demo, tests and benchmarks. Each target creates .venv on first use.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.mapqual-installed
DEMO   ?= demo_out

.PHONY: setup demo lint test bench clean-venv

setup: $(STAMP)

# open3d needs the system library libusb-1.0-0; install it when running as root.
$(STAMP): pyproject.toml
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing libusb-1.0-0 (needed by open3d)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	  else \
	    echo "open3d needs libusb-1.0-0; run: sudo apt-get update && sudo apt-get install -y libusb-1.0-0"; exit 1; \
	  fi; \
	fi
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
	$(VENV)/bin/mapqual warmup  # compile the numba kernels once (docs/benchmarks.md, "First run")
	@touch $@

demo: $(STAMP)
	$(VENV)/bin/mapqual demo -o $(DEMO)

# ruff (rules and format in pyproject.toml [tool.ruff]) and mypy ([tool.mypy], via .ci/typecheck,
# which lays out the installed package names the folders do not carry).
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	PY=$(PY) .ci/typecheck

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile tests

bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done
	$(PY) benchmarks/perf_table.py

clean-venv:
	rm -rf $(VENV)
