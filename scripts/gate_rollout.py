"""The perception gate's familiar rate per terrain type over stage-2 rollouts, as training computes it.

The stage-2 env (robots spread over every difficulty row unless --set says otherwise), the MultiAgentRunner with a
stage-2 checkpoint's agents, VAE and tau, its stochastic policies, `--rollouts` rollouts of num_steps_per_env steps
with no update. The rates are the runner's own Gate/rate/<type> (`GateStatistics`), and per difficulty row. The
issue's bar: >= 0.9 familiar on slope, stairs and discrete, <= 0.2 on gap, pit, highland and pillars. --edge-tau sets
the edge test's threshold (gate.edge_tau: e.g. the one scripts/gate_check.py measures for a checkpoint from before
the test); --no-edge-test reads E alone (the paper's test).

    python scripts/gate_rollout.py --checkpoint resources/policies/go2_mbc/stage2.pt --num-envs 64 --edge-tau 0.232
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json

import torch

from configs.overrides import apply_overrides, parse_set_args
from configs.terrain import TERRAIN_TYPES
from configs.train import train_cfg
from mbc_rl.algorithms.perception_gate import GateStatistics
from mbc_rl.checkpoint import load_checkpoint
from mbc_rl.runners.multi_agent_runner import MultiAgentRunner
from mbc_rl.runners.stage1_handoff import adopt_architecture

STAGE1_TYPES = ("slope", "stairs_up", "stairs_down", "discrete")  # the bar: familiar
NEW_TYPES = ("pit", "highland", "gap", "pillars")  # the bar: unfamiliar


class RowGateRunner(MultiAgentRunner):
    """The stage-2 runner whose gate statistics group by (terrain type, difficulty row): its env_tile_types names
    the cell, so the one `GateStatistics` the runner fills per step holds both the per-type and the per-row sums."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.num_rows = self.env.curriculum.num_rows
        self.gate_stats = GateStatistics(len(TERRAIN_TYPES) * self.num_rows, self.device)

    def env_tile_types(self) -> torch.Tensor:
        return super().env_tile_types() * self.num_rows + self.env.curriculum.levels

    def rates(self) -> dict:
        """The familiar rate overall, per type (with its share of samples) and per (type, row) cell visited."""
        sums = self.gate_stats.sums[:, 0].view(len(TERRAIN_TYPES), self.num_rows)  # column 0: sum of I_i
        counts = self.gate_stats.counts.view(len(TERRAIN_TYPES), self.num_rows)
        total, terrain = counts.sum().item(), self.env.terrain
        out = {"rate": sums.sum().item() / total, "rate_by_type": {}, "share_by_type": {}, "rate_by_row": {}}
        for t_id, t in enumerate(TERRAIN_TYPES):
            n = counts[t_id].sum().item()
            if n == 0:
                continue
            out["rate_by_type"][t] = sums[t_id].sum().item() / n
            out["share_by_type"][t] = n / total
            col = next(c for c in range(terrain.num_cols) if terrain.tile_type_ids[0, c] == t_id)
            out["rate_by_row"][t] = {f"row {r} (difficulty {float(terrain.tile_difficulty[r, col]):.2f})":
                                     round(sums[t_id, r].item() / counts[t_id, r].item(), 3)
                                     for r in range(self.num_rows) if counts[t_id, r] > 0}
        return out


def gate_rollout(checkpoint: str, num_envs: int, rollouts: int, device: str, env_set: list[str],
                 edge_tau: float | None, edge_test: bool, seed: int = 0) -> dict:
    import envs

    state = load_checkpoint(checkpoint, map_location=device)
    cfg = train_cfg(stage=2)
    apply_overrides(cfg, {"gate.edge_test": edge_test, "gate.edge_tau": edge_tau})
    train = adopt_architecture(cfg.to_rsl_rl_dict(), state)
    overrides = {"seed": seed, "terrain.max_init_level": 9, **parse_set_args(env_set)}
    env = envs.make_env("go2_mbc", num_envs=num_envs, device=device, stage=2, **overrides)
    torch.manual_seed(seed)
    with contextlib.redirect_stdout(io.StringIO()):  # the runner's set-up prints
        runner = RowGateRunner(env, train, device=device)
    runner.load_state(state, checkpoint, load_cfg={"actor": True, "critic": True, "iteration": True})
    obs = runner.env.get_observations().to(runner.device)  # the runner's env adds the agents' action groups
    runner.begin_iteration(runner.current_learning_iteration)  # resets the gate statistics once: they sum over all
    for _ in range(rollouts):
        obs = runner.collect_rollout(obs)
        for alg in runner.agents:
            alg.storage.clear()
    out = runner.rates()
    rates = out["rate_by_type"]
    return {"checkpoint": checkpoint, "robots": num_envs, "rollouts": rollouts,
            "steps_per_rollout": train["num_steps_per_env"], "tau": runner.gate.tau, "edge_tau": runner.gate.edge_tau,
            **out, "bar_met": all(rates[t] >= 0.9 for t in STAGE1_TYPES if t in rates)
            and all(rates[t] <= 0.2 for t in NEW_TYPES if t in rates)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default="resources/policies/go2_mbc/stage2.pt")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--rollouts", type=int, default=10)
    p.add_argument("--device", default="cpu")
    p.add_argument("--edge-tau", type=float, default=None, help="gate.edge_tau (m); default: the checkpoint's")
    p.add_argument("--no-edge-test", action="store_true", help="E alone (the paper's test)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE",
                   help="env config override (repeatable), e.g. terrain.max_init_level=4")
    args = p.parse_args()
    if args.device == "cpu":
        torch.set_num_threads(1)
    print(json.dumps(gate_rollout(args.checkpoint, args.num_envs, args.rollouts, args.device, args.env_set,
                                  args.edge_tau, not args.no_edge_test, args.seed), indent=2))


if __name__ == "__main__":
    main()
