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
    """The stage-2 runner whose gate statistics group by (terrain type, difficulty row) as well as by type."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.num_rows = self.env.curriculum.num_rows
        self.row_stats = GateStatistics(len(TERRAIN_TYPES) * self.num_rows, self.device)

    def begin_iteration(self, it: int) -> None:
        super().begin_iteration(it)
        self.row_stats.reset()

    def act(self, obs):
        out = super().act(obs)
        gate, errors = self.gate(obs[self.heightmap_key])  # the same test on the same maps (deterministic)
        groups = self.env_tile_types() * self.num_rows + self.env.curriculum.levels
        self.row_stats.add(gate, errors, self.percep_alg.actor.output_mean, groups)
        return out

    def rates_by_row(self) -> dict[str, dict[str, float]]:
        """{type: {"row <r> (difficulty <d>)": familiar rate}} for the (type, row) cells robots visited."""
        names = [f"{t}@{r}" for t in TERRAIN_TYPES for r in range(self.num_rows)]
        summary, out = self.row_stats.summary(names), {}
        difficulty = self.env.terrain.tile_difficulty
        for t_id, t in enumerate(TERRAIN_TYPES):
            cols = [c for c in range(self.env.terrain.num_cols) if self.env.terrain.tile_type_ids[0, c] == t_id]
            for r in range(self.num_rows):
                if f"rate/{t}@{r}" in summary:
                    d = float(difficulty[r, cols[0]]) if cols else float("nan")
                    out.setdefault(t, {})[f"row {r} (difficulty {d:.2f})"] = round(summary[f"rate/{t}@{r}"], 3)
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
    summary = runner.gate_stats.summary(TERRAIN_TYPES)
    rates = {t: summary.get(f"rate/{t}") for t in TERRAIN_TYPES if f"rate/{t}" in summary}
    return {"checkpoint": checkpoint, "robots": num_envs, "rollouts": rollouts,
            "steps_per_rollout": train["num_steps_per_env"], "tau": runner.gate.tau, "edge_tau": runner.gate.edge_tau,
            "rate": summary["rate"], "rate_by_type": rates,
            "share_by_type": {t: summary[f"share/{t}"] for t in rates}, "rate_by_row": runner.rates_by_row(),
            "bar_met": all(rates[t] >= 0.9 for t in STAGE1_TYPES if t in rates)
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
