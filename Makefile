# Every target sets up what it needs, idempotently, on a fresh Debian machine.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.korol-installed
# Offscreen MuJoCo rendering without a GPU: EGL over Mesa's llvmpipe.
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
# The DAPG expert policies: the workspace's copy when there is one (else they are fetched).
export KOROL_DAPG_DIR ?= $(firstword $(wildcard $(CURDIR)/../shared/experts/dapg /work/shared/experts/dapg))
DEBIAN_PACKAGES := libegl1 libgl1 libgl1-mesa-dri libglib2.0-0

.PHONY: help setup sysdeps test test-all repro bench-koopman clean-venv

help:
	@echo "make test           run the default test suite (sets everything up first)"
	@echo "make repro          run the whole pipeline: dvc repro"
	@echo "make test-all       tests including the slow ones"
	@echo "make bench-koopman  time the Koopman fit at p = 633"

setup: sysdeps $(STAMP)

# Debian packages for offscreen rendering; installed only when one is missing.
sysdeps:
	@missing=$$(for p in $(DEBIAN_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages: $$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

# The venv is rebuilt only when the lock or the project metadata changes.
$(STAMP): requirements.lock pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade "pip>=24"
	$(PY) -m pip install -q -r requirements.lock
	$(PY) -m pip install -q --no-deps -e .
	touch $@

test: setup
	$(PY) -m pytest -q

test-all: setup
	$(PY) -m pytest -q -m ""

repro: setup
	$(VENV)/bin/dvc repro

bench-koopman: setup
	$(PY) bench/koopman.py

clean-venv:
	rm -rf $(VENV)
