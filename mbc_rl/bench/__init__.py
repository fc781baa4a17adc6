"""One command, one process: physics, env and training throughput, the time split, GPU memory and the host syncs of
the rollout hot path. Prints one JSON object, then Markdown tables (docs/DESIGN.md, "Benchmarks").

    python -m mbc_rl.bench --device cuda --out bench.json          # the full bench
    python -m mbc_rl.bench --quick --device cpu --out bench.json   # CI size (tests/test_bench.py)
    python -m mbc_rl.bench --device cuda --tasks --train-stages 2  # only stage-2 training (makes its own stage-1 run)

Sections (each env is built, measured and freed before the next):
- env: for each task (go2_flat; go2_mbc on the stage-2 terrain with height-map noise and randomization on) and
  each world count: `env.step()` rate with random actions, and raw `mujoco_warp.step` on the same model and data
  (graph-captured on CUDA, envs.bench.raw_physics_rate); ratio = env steps/s / (physics steps/s / decimation).
- train: stage 1 (RoaRunner) and stage 2 (MultiAgentRunner, from a stage-1 checkpoint made by the stage-1 case in
  a temporary log dir) running their own `learn()`: a warm-up iteration, `--iterations` timed ones (one device sync
  at each iteration boundary), `--profile-iterations` profiled ones (a sync around every timed call, for the split),
  and one audit iteration (host-sync and op counts per call site). Proxies around env, alg, logger, gate and VAE
  trainer do the timing; the runners are not modified.
- memory: torch's peak allocation plus warp's memory-pool use per case (None on CPU).
"""

from mbc_rl.bench.cases import _train_dict
from mbc_rl.bench.cli import main
from mbc_rl.bench.sync_audit import SyncAudit
from mbc_rl.bench.timing import Timed
from mbc_rl.bench.training_probe import COARSE, SPLIT_ORDER

__all__ = ["COARSE", "SPLIT_ORDER", "SyncAudit", "Timed", "_train_dict", "main"]
