# The two commands of the README:
#   make benchmark   build everything needed and run the main job (writes results/)
#   make test        every test (Rust and Python) plus the lints
# Both are idempotent: the project-local .venv and the cargo build are reused when up to date.

SHELL := /bin/bash
export PATH := $(HOME)/.cargo/bin:$(PATH)
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMPS := .stamps
BIN := target/release/driveline
RESULTS := results

.PHONY: benchmark test build lint rust-test py-test accuracy bench-rust clean

benchmark: build $(STAMPS)/venv
	@mkdir -p $(RESULTS)
	$(BIN) paper --out $(RESULTS)
	$(PY) -m driveline_agents.paper_figures $(RESULTS)

test: build $(STAMPS)/venv lint rust-test py-test

build:
	cargo build --release --workspace --bins

$(STAMPS)/venv: agents/pyproject.toml
	@mkdir -p $(STAMPS)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e 'agents[test]'
	@touch $@

lint: $(STAMPS)/venv
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets --release -- -D warnings
	$(VENV)/bin/ruff check agents tests
	$(VENV)/bin/ruff format --check agents tests

rust-test:
	cargo test --release --workspace

py-test: build $(STAMPS)/venv
	$(PY) -m pytest -q tests

# Accuracy and cost of the integration schemes against the independent reference (README table).
accuracy:
	cargo run --release -p driveline --example accuracy_table

# criterion: one 10 ms control period of one instance (README figure).
bench-rust:
	cargo bench -p driveline --bench step

clean:
	rm -rf $(STAMPS) $(VENV) target
