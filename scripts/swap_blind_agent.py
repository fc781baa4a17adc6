"""A stage-2 file whose blind actor is a stage-1 file's: the stage-2 blind agent's drift priced, or undone.

Stage 2 trains the blind agent on at a fixed 1e-5; this puts back the stage-1 actor (with its history encoder and
estimator, which live in the actor) beside the stage-2 perceptive agent and critics, so the pair can be evaluated
as it is (`mbc_rl.eval --checkpoint OUT`) or trained on with the blind agent frozen (`train.py --stage 2
--init-weights OUT --train-set blind.ppo.learning_rate=0.0 ...`; docs/experiments/2026-12-23_gpu_protocol_stage2.md).

    python scripts/swap_blind_agent.py resources/policies/go2_mbc/stage2.pt resources/policies/go2_mbc/stage1.pt \
        --out /tmp/stage2_blind_from_stage1.pt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from anywhere

from mbc_rl.checkpoint import load_checkpoint  # noqa: E402


def swap_blind_agent(stage2: dict, stage1: dict, stage1_path: str) -> dict:
    """`stage2` with `stage1`'s actor as its blind actor (a new dict; the inputs are not changed)."""
    if "blind" not in stage2 or "percep" not in stage2:
        raise ValueError("the first file is not a stage-2 file (no 'blind' / 'percep' agents): pass a stage2.pt first")
    if "actor_state_dict" not in stage1 or "blind" in stage1:
        raise ValueError("the second file is not a stage-1 file (no top-level 'actor_state_dict'): pass a stage1.pt second")
    old, new = stage2["blind"]["actor_state_dict"], stage1["actor_state_dict"]
    if old.keys() != new.keys() or any(old[k].shape != new[k].shape for k in old):
        diff = sorted(k for k in old.keys() | new.keys() if k not in old or k not in new or old[k].shape != new[k].shape)
        raise ValueError(f"the two blind actors differ in layout ({', '.join(diff[:4])}): the stage-1 file is not the "
                         "architecture this stage 2 was trained from")
    out = dict(stage2)
    out["blind"] = {**stage2["blind"], "actor_state_dict": {k: v.clone() for k, v in new.items()}}
    out["blind_actor_from"] = {"path": stage1_path, "iter": stage1.get("iter")}  # provenance: what replaced what
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("stage2", help="a stage-2 file (shipped stage2.pt or a training checkpoint)")
    p.add_argument("stage1", help="the stage-1 file whose actor becomes the blind actor")
    p.add_argument("--out", required=True, help="where the new stage-2 file goes")
    args = p.parse_args(argv)
    for path in (args.stage2, args.stage1):
        if not Path(path).is_file():
            p.error(f"{path}: no such file")
    try:
        swapped = swap_blind_agent(load_checkpoint(args.stage2), load_checkpoint(args.stage1), args.stage1)
    except ValueError as err:
        p.error(str(err))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    torch.save(swapped, args.out)
    print(f"{args.out}: {args.stage2}'s perceptive agent and critics, {args.stage1}'s blind actor "
          f"(iteration {swapped['blind_actor_from']['iter']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
