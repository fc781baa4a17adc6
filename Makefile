# One virtual environment for everything; torch 2.13.0 first (the local CPU build on our machines).
VENV ?= .venv
# Headless MuJoCo rendering on machines without a display (play.py says so and goes on if GL is missing).
export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa
PY := $(VENV)/bin/python

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev]"
	touch $@

install: $(VENV)/.installed

demo: $(VENV)/.installed
	$(PY) play.py --drop-heightmap-at 5s --terrain stairs --num-envs 8 --duration 10s --device cpu --out out/demo

test: $(VENV)/.installed
	OMP_NUM_THREADS=1 $(PY) -m pytest -q tests  # one torch thread: tiny ops on 2 cores run faster unthreaded

bench: $(VENV)/.installed
	$(PY) -m envs.bench --task go2_flat --num-envs 64 --device cpu

.PHONY: install demo test bench
