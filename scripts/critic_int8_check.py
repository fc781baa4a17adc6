"""How far a stage-2 file's int8 critics (`ship_policy.py --int8-critics`) move the values its float16 critics give,
on the states the shipped controller visits:

    python scripts/critic_int8_check.py FLOAT16_FILE INT8_CRITICS_FILE [--terrains stairs discrete] [--num-envs 64]

The first file's controller walks each play terrain (map on); every visited state goes through both files' critics
(blind and perceptive). Prints JSON: per terrain and agent, the values' mean and spread and the mean and largest
absolute difference between the two files.
"""

from __future__ import annotations

import argparse
import json

import torch
from tensordict import TensorDict

from mbc_rl.checkpoint import load_checkpoint, zero_obs
from mbc_rl.controller import load_controller
from mbc_rl.obs_layout import BLIND_ACTION, PERCEP_ACTION
from mbc_rl.rollout import make_protocol_env, play_terrain
from rsl_rl.utils import resolve_class


def critics(state: dict) -> dict[str, torch.nn.Module]:
    """Each agent's critic as training built it (its rsl-rl class and obs groups from the file's config)."""
    cfg = state["train_cfg"]
    obs = zero_obs({**state["obs_shapes"], PERCEP_ACTION: (state["num_actions"],),
                    BLIND_ACTION: (state["num_actions"],)}, "cpu")
    nets = {}
    for agent, agent_cfg in (("blind", cfg), ("percep", cfg["percep"])):
        critic_class, critic_cfg = resolve_class(agent_cfg["critic"])
        nets[agent] = critic_class(obs, agent_cfg["obs_groups"], "critic", 1, **critic_cfg).eval()
        nets[agent].load_state_dict(state[agent]["critic_state_dict"])
    return nets


@torch.no_grad()
def visited_critic_obs(path: str, terrain: str, num_envs: int, steps: int) -> TensorDict:
    """[steps * num_envs] observations along the file's own rollout, with both agents' actions of the step before
    (zero after a reset, mbc_rl/obs_layout.py): what the critics read."""
    env = make_protocol_env("go2_mbc", num_envs, "cpu", play_terrain(terrain), steps)
    controller = load_controller(path, "cpu")
    obs = env.get_observations()
    controller.begin(num_envs)
    last = {a: torch.zeros(num_envs, env.num_actions) for a in (PERCEP_ACTION, BLIND_ACTION)}
    rows = []
    for _ in range(steps):
        out = controller.act(obs)
        rows.append(TensorDict({**dict(obs.items()), **last}, batch_size=[num_envs]))
        obs, _, dones, _ = env.step(out.actions)
        controller.reset_envs(dones)
        alive = (~dones.bool()).float().unsqueeze(1)
        last = {PERCEP_ACTION: out.a_percep * alive, BLIND_ACTION: out.a_blind * alive}
    return torch.cat(rows)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser()
    p.add_argument("float16_file")
    p.add_argument("int8_critics_file")
    p.add_argument("--terrains", nargs="+", default=["stairs", "discrete"])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=300)
    args = p.parse_args(argv)
    ref, quant = (critics(load_checkpoint(f, "cpu")) for f in (args.float16_file, args.int8_critics_file))
    report = {}
    for terrain in args.terrains:
        x = visited_critic_obs(args.float16_file, terrain, args.num_envs, args.steps)
        for agent in ("blind", "percep"):
            with torch.no_grad():
                v = ref[agent](x).squeeze(1)
                d = (v - quant[agent](x).squeeze(1)).abs()
            report[f"{terrain}/{agent}"] = {"states": len(x), "value_mean": round(v.mean().item(), 4),
                                            "value_std": round(v.std().item(), 4),
                                            "abs_diff_mean": round(d.mean().item(), 5),
                                            "abs_diff_max": round(d.max().item(), 5)}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
