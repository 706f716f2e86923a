# sfmdepth — `make help` lists the targets. `make test` is what CI runs.
SHELL := /bin/bash
VENV  ?= .venv
PY    := $(VENV)/bin/python
BOOT_PYTHON ?= python3
# Rust and build inputs of the extension: touching any of them rebuilds it.
RUST_SRC := $(shell find crates -name '*.rs' -o -name Cargo.toml 2>/dev/null) Cargo.toml pyproject.toml
STAMP := $(VENV)/.sfmdepth-installed
PYTEST_ARGS ?=

.PHONY: help dev test test-rust test-python test-fast test-heavy bench demo lint clean fuzz

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | column -t -s $$'\t'

$(PY):
	$(BOOT_PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# One install step: maturin builds the extension in release mode into python/warpcore and installs
# the package (editable) with its pinned dependencies from pyproject.toml, torch included.
# PIP_NO_CACHE_DIR: torch and its CUDA libraries are ~5 GB; a wheel cache beside the install would
# double that on the disk (a CI run once failed with "No space left on device" in this step).
$(STAMP): export PIP_NO_CACHE_DIR := 1
$(STAMP): $(PY) $(RUST_SRC)
	$(PY) -m pip install --quiet "$$(grep -oE 'maturin[>=<~]=[0-9.]+' pyproject.toml | head -n1)"
	VIRTUAL_ENV=$(abspath $(VENV)) PATH=$(abspath $(VENV))/bin:$$PATH \
		$(VENV)/bin/maturin develop --release --extras dev,export --quiet
	touch $@

dev: $(STAMP) ## create .venv, install dependencies, build the extension (editable)

test-rust: ## cargo test of the pure crates
	cargo test --quiet

test-python: $(STAMP) ## pytest, every test but the heavy ones (about 5.5 minutes on 2 cores)
	$(PY) -m pytest -m "not heavy" $(PYTEST_ARGS)

test: test-rust test-python ## everything CI runs: cargo test, then pytest

test-fast: $(STAMP) ## quick loop while developing: pytest without the tests marked slow
	$(PY) -m pytest -m "not slow and not heavy" $(PYTEST_ARGS)

test-heavy: $(STAMP) ## the tests too heavy for CI: torch.compile on CPU (about 8 minutes on 2 cores)
	$(PY) -m pytest -m heavy $(PYTEST_ARGS)

bench: $(STAMP) ## side-by-side benchmarks, printed as ms and ratios
	cargo build --release --quiet -p kitti-eval
	$(PY) bench/run_all.py

demo: $(STAMP) ## the main job: synthetic video -> trained depth model -> KITTI evaluation
	$(PY) -m sfmdepth.demo

fuzz: $(STAMP) ## longer property-based fuzzing of every reader (kitti-eval: 4096 cases each; Python: 2000)
	PROPTEST_CASES=4096 cargo test --release -p kitti-eval --test fuzz
	SFMDEPTH_FUZZ_EXAMPLES=2000 $(PY) -m pytest -q tests/robustness/test_reader_fuzz.py

lint: $(STAMP) ## cargo fmt --check, clippy -D warnings, ruff check, ruff format --check, the stub check
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests bench
	$(VENV)/bin/ruff format --check python tests bench
	$(PY) -m pytest -q tests/bindings/test_stubs.py

clean: ## remove build outputs (keeps .venv)
	cargo clean
	rm -f $(STAMP) python/warpcore/_native*.so
