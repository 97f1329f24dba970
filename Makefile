# The two commands of the README: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
STAMP_TEST := $(VENV)/.installed-test
DEMO_OUT ?= demo_out

.PHONY: demo test test-slow venv install install-test bench bench-deps clean clean-test-cache

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip wheel setuptools

# torch is installed first and pinned, so that no dependency can pull a CUDA build.
$(STAMP): $(BIN)/python pyproject.toml constraints.txt
	$(BIN)/pip install -q -c constraints.txt -e .
	touch $@

$(STAMP_TEST): $(STAMP)
	$(BIN)/pip install -q -c constraints.txt "torch==2.13.0"
	$(BIN)/pip install -q -c constraints.txt -e '.[test]'
	touch $@

install: $(STAMP)
install-test: $(STAMP_TEST)

demo: $(STAMP)
	$(BIN)/sculptjax demo --out $(DEMO_OUT)

# One pytest worker per core (pytest-xdist); a module's tests stay on one worker (module fixtures).
TEST_WORKERS ?= auto
TEST_DIST ?= loadscope
# Local runs keep XLA's compiled programs in JAX's persistent compilation cache, in the user's cache
# folder (not the checkout), so a second `make test`, or one in a fresh clone, skips compilation.
# Every program is kept (most test programs compile in well under a second). Entries not read for
# 14 days are deleted before each run; JAX's own size cap is not used, since it rescans the whole
# folder on every write. CI (CI=true) runs clean, without the cache.
TEST_CACHE_DIR ?= $(or $(XDG_CACHE_HOME),$(HOME)/.cache)/sculptjax/jax-tests
ifneq ($(CI),true)
TEST_CACHE := JAX_COMPILATION_CACHE_DIR=$(TEST_CACHE_DIR) JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0
TEST_CACHE_PRUNE := (mkdir -p $(TEST_CACHE_DIR) && find $(TEST_CACHE_DIR) -type f -atime +14 -delete) || true
else
TEST_CACHE_PRUNE := true
endif
PYTEST := HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 $(TEST_CACHE) $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist $(TEST_DIST)
# `make test`: every test not marked slow. pytest's exit 5 (no test collected) fails it.
# It compiles under XLA:CPU's cheap pipeline (tests/conftest.py, SCULPTJAX_TEST_XLA).
test: $(STAMP_TEST)
	$(TEST_CACHE_PRUNE)
	SCULPTJAX_TEST_XLA=cheap $(PYTEST) -m "not slow" tests; rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; fi; exit $$rc

# `make test-slow`: the tests marked slow (sizes a property needs that do not fit `make test`; each
# has a fast twin there) and those marked default_xla (programs that agree bit for bit under the
# default pipeline: `make test` checks them to rounding), under the default pipeline. No test
# marked (exit 5) is no failure: the set may be empty.
test-slow: $(STAMP_TEST)
	$(TEST_CACHE_PRUNE)
	$(PYTEST) -m "slow or default_xla" tests; rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo "make test-slow: no test is marked slow" >&2; rc=0; fi; exit $$rc

# The peers of the benchmarks: pyrender on OSMesa and Mitsuba 3 (llvm_ad_rgb needs libllvm19).
bench-deps: $(STAMP_TEST)
	apt-get update -qq && apt-get install -y -qq libosmesa6 libllvm19
	$(BIN)/pip install -q -c constraints.txt -e '.[test,bench]'
	$(BIN)/pip install -q --no-deps PyOpenGL==3.1.7

bench: bench-deps
	HF_HUB_OFFLINE=1 PYOPENGL_PLATFORM=osmesa $(BIN)/python -m benchmarks.raster
	HF_HUB_OFFLINE=1 $(BIN)/python -m benchmarks.arap
	HF_HUB_OFFLINE=1 $(BIN)/python -m benchmarks.extract
	HF_HUB_OFFLINE=1 $(BIN)/python -m benchmarks.nerf
	HF_HUB_OFFLINE=1 $(BIN)/python -m benchmarks.unet
	HF_HUB_OFFLINE=1 $(BIN)/python -m benchmarks.vae_clip --small
	HF_HUB_OFFLINE=1 $(BIN)/python -m benchmarks.metrics
	HF_HUB_OFFLINE=1 $(BIN)/python -m benchmarks.enhance

clean:
	rm -rf $(VENV) $(DEMO_OUT)

clean-test-cache:
	rm -rf $(TEST_CACHE_DIR)
