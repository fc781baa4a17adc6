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

# docs/RESULTS.md for the shipped controller: both paper protocols, the drop-at-5 s plays (both agents, blind agent alone; lower stair risers) the exported controller in C MuJoCo (sim-to-sim), the blind agent alone under perception failure and the comparison table of every method, on the CPU (53 min on a 2-core AMD EPYC with all nine methods trained, 37 with eight on a faster day)
POLICY ?= resources/policies/go2_mbc/stage2.pt
# the stage-1 blind agent alone, under the same perception-failure protocol (it owns the stairs in MBC)
BLIND ?= resources/policies/go2_mbc/stage1.pt
RES ?= out/results
# the shipped stage2.pt at the paper's robot counts (GPU runs, JSON kept in docs/runs; the page refuses them when stage2.pt changes)
PAPER_SCALE ?= docs/runs/2026-12-25_h100_s43_eval_perception_failure.json docs/runs/2026-12-25_h200_s45_eval_tough.json
# stair risers (m) below the protocol's 0.13 m: where the climb, not the drop, sets the walking share
RISES ?= 0.05 0.08 0.10
results: $(VENV)/.installed
	$(PY) play.py --checkpoint $(POLICY) --drop-heightmap-at 5s --terrain stairs --num-envs 8 --duration 10s --device cpu --out $(RES)/play_stairs
	$(PY) play.py --checkpoint $(POLICY) --drop-heightmap-at 5s --terrain discrete --num-envs 8 --duration 10s --device cpu --out $(RES)/play_discrete
	$(PY) play.py --checkpoint $(POLICY) --drop-heightmap-at 5s --percep-off-after-drop --terrain stairs --num-envs 8 --duration 10s --device cpu --out $(RES)/play_stairs_blind
	$(PY) play.py --checkpoint $(POLICY) --drop-heightmap-at 5s --percep-off-after-drop --terrain discrete --num-envs 8 --duration 10s --device cpu --out $(RES)/play_discrete_blind
	for rise in $(RISES); do $(PY) play.py --checkpoint $(POLICY) --drop-heightmap-at 5s --terrain stairs --stair-rise $$rise --num-envs 8 --duration 10s --device cpu --no-video --out $(RES)/rise_$$rise || exit 1; done
	$(PY) -m mbc_rl.eval --protocol perception-failure --checkpoint $(POLICY) --device cpu --num-envs 32 --out $(RES)/eval
	$(PY) -m mbc_rl.eval --protocol perception-failure --checkpoint $(BLIND) --device cpu --num-envs 32 --out $(RES)/eval_blind
	$(PY) -m mbc_rl.eval --protocol tough --checkpoint $(POLICY) --device cpu --trials 2 --envs-per-trial 8 --out $(RES)/eval
	$(PY) -m mbc_rl.export --checkpoint $(POLICY) --out $(RES)/controller
	for t in stairs stairs_down discrete; do $(PY) -m mbc_rl.sim2sim --controller $(RES)/controller --terrain $$t --mode off --num-robots 16 --duration 20s --out $(RES)/sim2sim/$${t}_off || exit 1; done
	$(PY) -m mbc_rl.sim2sim --controller $(RES)/controller --terrain stairs --mode drop --drop-heightmap-at 5s --num-robots 16 --duration 20s --out $(RES)/sim2sim/stairs_drop
	$(PY) -m mbc_rl.sim2sim --controller $(RES)/controller --terrain flat --mode on --num-robots 16 --duration 20s --out $(RES)/sim2sim/flat_on
	$(PY) -m mbc_rl.sim2sim.table --runs $(RES)/sim2sim --warp $(notdir $(POLICY))=$(RES)/eval/eval_perception_failure.json --out $(RES)/sim2sim_table.md > /dev/null
	$(PY) -m mbc_rl.eval --protocol perception-failure --methods all --device cpu --num-envs 32 --out $(RES)/methods
	$(PY) scripts/write_results.py --methods-table $(RES)/methods/methods_perception_failure.md --sim2sim $(RES)/sim2sim_table.md --eval $(RES)/eval --blind-eval $(RES)/eval_blind --paper-scale $(PAPER_SCALE) --play $(RES)/play_stairs $(RES)/play_discrete \
		$(RES)/play_stairs_blind $(RES)/play_discrete_blind --rises $(foreach rise,$(RISES),$(RES)/rise_$(rise)) $(RES)/play_stairs \
		--curves docs/figures/stage1_training.png docs/figures/stage1_finetune.png docs/figures/stage1_sigma_levels.png docs/figures/stage2_training.png docs/figures/ablations.png docs/figures/ablations_s33.png --out docs/RESULTS.md

.PHONY: install demo test bench results
