VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow bench docs clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev,brax,docs,gym]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/jmpc demo

# The default tier compiles with LLVM at -O0 (XLA's HLO passes are unchanged, fast math stays off;
# the tests' programs are small, so compiling dominates): about a fifth off its wall time
# (docs/results/ci.md, session 22). The slow tier, which runs long closed loops, keeps the default.
TEST_XLA_FLAGS ?= --xla_force_host_platform_device_count=2 --xla_backend_optimization_level=0

test: $(STAMP)
	XLA_FLAGS="$${XLA_FLAGS:-$(TEST_XLA_FLAGS)}" $(PY) -m pytest -n 2 --dist loadfile --no-loadscope-reorder --durations=30

test-slow: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadfile --no-loadscope-reorder --durations=30 -m slow

bench: $(STAMP)
	$(PY) benchmarks/perf.py --quick

docs: $(STAMP)
	$(PY) -m mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV)
