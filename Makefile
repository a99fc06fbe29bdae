# posevox: the two commands a new user needs are `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEVSTAMP := $(VENV)/.installed-dev
# Debian libraries Open3D needs to import (see ../shared/FACTS.md); skipped where present.
SYSDEPS := libgl1 libegl1 libusb-1.0-0

.PHONY: demo test lint bench sysdeps clean

sysdeps:
	@missing=""; for p in $(SYSDEPS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get install -y -q $$missing >/dev/null 2>&1 || { $$SUDO apt-get update -q >/dev/null 2>&1 && $$SUDO apt-get install -y -q $$missing >/dev/null 2>&1; } || \
	  { echo "could not install$$missing with apt-get: install them with your package manager (Open3D needs them)"; exit 1; }; \
	fi

$(BIN)/python:
	$(PY) -m venv $(VENV)

# torch is pinned to the CPU wheel first so that pip does not fetch a CUDA build for the range.
# The user install has ONNX Runtime (the onnx extra): `posevox train` then writes and checks the
# INT8 graphs, and `posevox run` serves them at the speed the README gives.
$(STAMP): pyproject.toml | $(BIN)/python sysdeps
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0 || $(BIN)/pip install -q torch
	$(BIN)/pip install -q -e ".[ros,onnx]"
	touch $@

$(DEVSTAMP): $(STAMP)
	$(BIN)/pip install -q -e ".[dev,ros,onnx]"
	touch $@

demo: $(STAMP)
	$(BIN)/posevox demo --out out/demo

lint: $(DEVSTAMP)
	$(BIN)/ruff check src tests bench
	$(BIN)/mypy

test: $(DEVSTAMP) lint
	$(BIN)/pytest -q

bench: $(STAMP)
	mkdir -p out/bench
	$(BIN)/python bench/generate.py --n 200 > out/bench/generate.json
	$(BIN)/python bench/voxelise.py --out out/bench/voxelise.json

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache
