# PointGrasp — `make help` lists the targets.
# Everything lives in .venv/ at the repo root; every target installs what it needs.

SHELL := /bin/bash
.DEFAULT_GOAL := help
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
export CARGO_TERM_COLOR ?= never
# Core sources: the extension is rebuilt when any of them changes.
RUST_SRC := $(shell find crates -name '*.rs' -o -name Cargo.toml) Cargo.toml pyproject.toml

.PHONY: help
help: ## Show this help
	@grep -E '^[a-zA-Z_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  \033[36m%-12s\033[0m %s\n", $$1, $$2}'

.PHONY: system-deps
system-deps: ## Debian packages the open3d wheel needs (libusb-1.0-0)
	@if ! ldconfig -p | grep -q libusb-1.0.so.0; then \
		echo "installing libusb-1.0-0 (needed by open3d)"; \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq libusb-1.0-0 libgomp1; \
	fi

$(VENV)/.deps: pyproject.toml | system-deps
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q "maturin>=1.7,<2" numpy "onnxruntime>=1.17" "pyserial>=3.5" "pillow>=10" "rich>=13" \
		"open3d==0.20.0" "pyrealsense2>=2.55" "pytest>=8" "hypothesis>=6.100" "ruff>=0.5" "mypy>=1.10" "matplotlib>=3.7" "onnx>=1.15"
	touch $@

.PHONY: install
install: $(VENV)/.built ## Create .venv, install dependencies, build the extension (release)

$(VENV)/.built: $(VENV)/.deps $(RUST_SRC)
	$(VENV)/bin/maturin develop --release -q
	touch $@

.PHONY: build-dev
build-dev: $(VENV)/.deps ## Debug build of the extension into .venv (fast compile)
	$(VENV)/bin/maturin develop -q
	rm -f $(VENV)/.built

.PHONY: demo
demo: install ## Set up and run the demo (synthetic approach sequence -> glove)
	$(VENV)/bin/pointgrasp demo --out out/demo

.PHONY: lint
lint: $(VENV)/.built ## rustfmt, clippy -D warnings, ruff, stub check
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -q -- -D warnings
	$(VENV)/bin/ruff check python tests benches
	$(VENV)/bin/ruff format --check python tests benches
	$(PY) -m mypy.stubtest pointgrasp._core --allowlist .stubtest-allowlist

.PHONY: format
format: ## Format Rust and Python sources
	cargo fmt --all
	$(VENV)/bin/ruff format python tests benches
	$(VENV)/bin/ruff check --fix python tests benches

.PHONY: test-rust
test-rust: ## cargo test (core)
	cargo test -p pg-core -q

.PHONY: test-python
test-python: $(VENV)/.built ## pytest
	$(PY) -m pytest -q

.PHONY: test
test: install lint test-rust test-python ## Set up, lint, and run every test

.PHONY: bench
bench: install ## criterion benches + timings against Open3D, renderer, pipeline (1 and 2 threads), live loop, handles
	cargo bench -p pg-core
	$(PY) benches/vs_open3d.py
	$(PY) benches/render_vs_open3d.py
	$(PY) benches/pipeline_vs_open3d.py
	$(PY) benches/pipeline_threads.py
	$(PY) benches/loop_latency.py
	$(PY) benches/segmentation.py --rust-threads 1
	$(PY) benches/handle_pipeline.py

.PHONY: clean
clean: ## Remove build outputs (keeps .venv)
	cargo clean
	rm -rf out $(VENV)/.built
