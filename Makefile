# Every target sets up what it needs, idempotently, on a fresh Debian machine.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.korol-installed
# dvc.yaml's commands call korol-stage: the venv's bin comes first on PATH.
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
# Offscreen MuJoCo rendering without a GPU: EGL over Mesa's llvmpipe.
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
# The DAPG expert policies: the workspace's copy when there is one (else they are fetched).
export KOROL_DAPG_DIR ?= $(wildcard $(CURDIR)/../shared/experts/dapg)
DEBIAN_PACKAGES := libegl1 libgl1 libgl1-mesa-dri libglib2.0-0

.PHONY: help setup sysdeps test test-ray test-e2e test-all repro repro-timed repro-profile repro-paper repro-paper-10 bench bench-ratios bench-precision bench-koopman bench-demos bench-dataset bench-korol bench-checkpoint bench-dp-flops clean-venv

help:
	@echo "make test           run the default test suite in TEST_WORKERS=$(TEST_WORKERS) processes (sets everything up first)"
	@echo "make repro          run the whole pipeline: dvc repro"
	@echo "make repro-timed    the same, then every stage's wall time by stage kind and task [TIMES=file.csv]"
	@echo "make repro-paper    queue the paper profile (profiles/paper.yaml), 5 seeds, as dvc experiments (GPU machine)"
	@echo "make repro-paper-10 queue Table 1's 10-demo column (profiles/paper-10.yaml), 5 seeds, on this CPU"
	@echo "make repro-profile PROFILE=name [JOBS=n]   queue any profile of profiles/ (n experiments at once)"
	@echo "make test-ray       the Ray backend's tests on one loopback cluster (about 1 min)"
	@echo "make test-e2e       the end-to-end dvc repro test (5-8 min)"
	@echo "make test-all       tests including the slow and end-to-end ones"
	@echo "make bench          every benchmark below (after make repro: they read its data)"
	@echo "make bench-ratios   each hot path against its limit here: training step / encoder, generation / sim + render, evaluation / sim"
	@echo "make bench-precision  the encoder in float32 against bf16 autocast + channels-last, 64-256 px"
	@echo "make bench-koopman  time the Koopman fit at p = 633"
	@echo "make bench-demos    expert yield, sim and render speed, 50 seeds per ADROIT task"
	@echo "make bench-dataset  store build and sampler throughput against raw reads"
	@echo "make bench-korol    a KOROL training step against the encoder alone"
	@echo "make bench-checkpoint  save and load of a latest.pt with and without its checksum"
	@echo "make bench-dp-flops  Diffusion Policy at the paper profile's scale: FLOPs, steps, GPU hours at an assumed rate"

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
	# torch pulls triton (for torch.compile on GPUs, unused here); its bundled LLVM and Mesa's
	# llvmpipe crash one process that has both (segfault importing triton after an EGL context).
	$(PY) -m pip uninstall -y -q triton
	touch $@

# The default tests in TEST_WORKERS processes (pytest-xdist; 0: this one), a test file at a time
# each, so a module's fixtures are built once (docs/budgets.md has the timings).
TEST_WORKERS ?= 2
test: setup
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=25   # the 25 slowest, for the test budget

test-ray: setup   # the Ray backend on a loopback cluster, one cluster for the run (CI runs it after make test)
	$(PY) -m pytest -q -m ray

test-e2e: setup   # the end-to-end dvc repro test (CI runs it after make test-ray)
	$(PY) -m pytest -q -m e2e

test-all: setup
	$(PY) -m pytest -q -m ""

# Stages spool their MLflow runs (korol/tracking.py; 2.5 s a stage saved) and one process logs
# them all at the end, also when dvc repro fails; KOROL_TRACKING=on|off in the caller's
# environment wins.
TRACKING = KOROL_TRACKING=$${KOROL_TRACKING:-spool}
FLUSH = status=$$?; $(VENV)/bin/korol-stage flush-runs; exit $$status

repro: setup
	$(TRACKING) $(VENV)/bin/dvc repro; $(FLUSH)

# the same, with every stage's wall time summed by stage kind and by task at the end
# (bench/repro_times.py; TIMES=file.csv also writes them per stage)
repro-timed: setup
	$(TRACKING) $(PY) bench/repro_times.py $(if $(TIMES),--csv $(TIMES)) -- $(VENV)/bin/dvc repro; $(FLUSH)

# Profiles (profiles/<name>.yaml): params overrides and training seeds, one queued DVC experiment
# per seed (korol-stage profile prints the commands). paper: the paper's scale, for a GPU machine;
# paper-10: Table 1's 10-demo column on this CPU.
PROFILE ?= paper-10
JOBS ?= 1   # experiments run at once (dvc queue start --jobs); each takes the cores its stages ask for
repro-profile: setup
	$(VENV)/bin/korol-stage profile profiles/$(PROFILE).yaml --run
	$(VENV)/bin/dvc queue start --jobs $(JOBS)
	@echo "queued; follow with: dvc queue status, then dvc exp show"

repro-paper:
	$(MAKE) repro-profile PROFILE=paper

repro-paper-10:
	$(MAKE) repro-profile PROFILE=paper-10

bench: bench-ratios bench-precision bench-koopman bench-dataset bench-korol bench-demos bench-checkpoint bench-dp-flops

bench-ratios: setup
	$(PY) bench/ratios.py

bench-precision: setup
	$(PY) bench/precision.py

bench-koopman: setup
	$(PY) bench/koopman.py

bench-demos: setup
	$(PY) bench/demos.py door tool relocation reorientation

bench-dataset: setup
	$(PY) bench/dataset.py --demos data/demos/door --task door

bench-korol: setup
	$(PY) bench/korol_step.py --store data/datasets/door.zarr

bench-dp-flops: setup
	$(PY) bench/dp_flops.py

bench-checkpoint: setup
	$(PY) bench/checkpoint.py

clean-venv:
	rm -rf $(VENV)
