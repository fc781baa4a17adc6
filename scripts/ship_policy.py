"""Turn a training checkpoint into the weights we ship: no optimizer states, tensors in float16.

    python scripts/ship_policy.py CKPT --stage 1 --card "NVIDIA H100 80GB HBM3" --num-envs 4096
    python scripts/ship_policy.py CKPT --method baseline --stage 1 --card ...    # a comparison method's run
    python scripts/ship_policy.py CKPT --stage 1 --vae-from resources/policies/go2_mbc/stage1.pt --card ...
        # a blind-agent fine-tune: its actor and critic, the shipped VAE and tau (the stage-2 files name that VAE)

Writes resources/policies/go2_mbc/stage<k>.pt (another --method: its shipped file, mbc_rl/methods.py) and updates
manifest.json beside it; --print-dest prints that path and writes nothing. --deploy-only also drops the critics: the
file plays, evaluates and exports, but does not go on training (scripts/device_train.sh ships a comparison method so,
which keeps the tree under its 12 MB; its run's full checkpoint trains on). A stage-2 file whose VAE is its shipped
stage-1 file's (stage 2 keeps the VAE frozen) names that file instead of copying it (`vae_from`, 0.6 MB less), and
`mbc_rl.checkpoint.load_checkpoint` reads it back from there. --int8 (with --deploy-only) halves it
again: Linear weights as int8 with a float16 scale per row, which `mbc_rl.checkpoint.load_checkpoint` turns back into
float32 (a comparison row's file; docs/DESIGN.md gives the measured effect on the protocol). --int8-critics quantizes
the critics alone: they never act, they only warm-start a fine-tune, so every measured number (the actors', the VAE's)
stays the float16 file's, in 0.3 MB less per critic (MBC's shipped files; DESIGN, "The comparison methods", "The
table"). The file keeps the
checkpoint's format, so `load_blind_agent`, `--stage1-checkpoint` and `load_mbc_policy` read it as they
read a full checkpoint (load_state_dict casts the float16 tensors back to the models' float32).
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
from pathlib import Path

import torch

from mbc_rl.checkpoint import atomic_save, load_checkpoint, quantize_int8, vae_fingerprint
from mbc_rl.methods import METHODS, POLICIES_DIR, get_method


def destination(method_name: str, stage: int, root: Path = POLICIES_DIR) -> Path:
    """Where a stage's weights ship: the method's shipped file for its last stage, stage<k>.pt beside it otherwise."""
    method = get_method(method_name)
    if stage not in method.stages:
        raise SystemExit(f"ship_policy: --method {method_name} trains stage {' or '.join(map(str, method.stages))}, "
                         f"not {stage}")
    if stage not in method.deployable_stages:
        raise SystemExit(f"ship_policy: --method {method_name}'s stage {stage} does not deploy (its `deploys`, "
                         f"mbc_rl/methods.py), so nothing ships; its run's checkpoint is what stage "
                         f"{method.deployable_stages[-1]} starts from")
    shipped = method.shipped_checkpoint(root)
    return shipped if stage == method.stages[-1] else shipped.with_name(f"stage{stage}.pt")


def strip(obj, deploy_only: bool = False):
    """Drop optimizer states and the terrain levels (training state, not policy), with `deploy_only` the critics too;
    float tensors to float16."""
    def kept(key) -> bool:
        training_state = "optimizer" in str(key) or key == "curriculum_levels"
        return not training_state and not (deploy_only and key == "critic_state_dict")
    if isinstance(obj, dict):
        return {k: strip(v, deploy_only) for k, v in obj.items() if kept(k)}
    if isinstance(obj, torch.Tensor) and obj.is_floating_point():
        return obj.detach().to("cpu", torch.float16)
    return obj


def quantize_critics(obj):
    """Every `critic_state_dict` (at any depth: a stage-2 file has one per agent) as `quantize_int8` writes it."""
    if isinstance(obj, dict):
        return {k: quantize_int8(v) if k == "critic_state_dict" else quantize_critics(v) for k, v in obj.items()}
    return obj


def share_vae(shipped: dict) -> dict:
    """A stage-2 file whose VAE is its stage-1 file's (trained in stage 1, frozen in stage 2) names that file
    (`vae_from`) instead of copying it, when the stage-1 file is a repo-relative path that exists: 0.6 MB less."""
    source = (shipped.get("stage1") or {}).get("checkpoint")
    if "vae_state_dict" not in shipped or not source or Path(source).is_absolute() or not Path(source).is_file():
        return shipped
    theirs = load_checkpoint(source, map_location="cpu").get("vae_state_dict") or {}
    mine = shipped["vae_state_dict"]
    if theirs.keys() != mine.keys() or not all(torch.equal(mine[k], theirs[k].to(mine[k].dtype)) for k in mine):
        return shipped
    return {**{k: v for k, v in shipped.items() if k != "vae_state_dict"}, "vae_from": source,
            "vae_sha": vae_fingerprint(mine)}


# a stage-1 file's VAE: its weights, the tau measured on it and that measurement's statistics
VAE_KEYS = ("vae_config", "vae_state_dict", "vae_tau", "vae_tau_paper", "vae_tau_stats", "vae_edge_tau",
            "vae_map_grid", "vae_holdout_mask")


def keep_vae(shipped: dict, source: dict) -> dict:
    """`shipped` (a stage-1 file) with `source`'s VAE: a blind-agent fine-tune ships beside the stage-2 files that
    name the shipped VAE (`vae_from`), which the fine-tune's own, still-training copy would replace under them."""
    missing = [k for k in VAE_KEYS if k not in source]
    if missing:
        raise SystemExit(f"--vae-from: the file has no {', '.join(missing)} (fix: give a stage-1 file)")
    if source["vae_config"] != shipped.get("vae_config"):
        raise SystemExit(f"--vae-from: its VAE is {source['vae_config']}, the checkpoint's {shipped.get('vae_config')} "
                         "(fix: give the stage-1 file this run was fine-tuned from)")
    return {**shipped, **{k: source[k] for k in VAE_KEYS}, "vae_iter": source.get("vae_iter", source["iter"])}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser()
    p.add_argument("checkpoint", nargs="?")
    p.add_argument("--method", default="mbc", choices=list(METHODS), help="whose run it is (default mbc)")
    p.add_argument("--stage", type=int, choices=(1, 2), required=True)
    p.add_argument("--print-dest", action="store_true", help="print where the weights would ship, and stop")
    p.add_argument("--deploy-only", action="store_true", help="drop the critics too (plays, evaluates, exports)")
    p.add_argument("--int8", action="store_true", help="with --deploy-only: Linear weights as int8, one float16 scale "
                   "per row (half the file: a comparison row's weights, so the table's rows fit the tree)")
    p.add_argument("--int8-critics", action="store_true", help="the critics alone as int8: the file trains on from "
                   "them, and acts exactly as the float16 file does")
    p.add_argument("--root", type=Path, default=POLICIES_DIR, help="the policies folder (default resources/policies)")
    p.add_argument("--card")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--steps-per-env", type=int, default=21)
    p.add_argument("--git-commit", help="the commit the run trained at (default: HEAD)")
    p.add_argument("--date", help="the day the run trained (default: today; a reshipped file keeps its own)")
    p.add_argument("--vae-from", type=Path, help="stage 1: keep this stage-1 file's VAE and tau (the shipped "
                   "stage1.pt's, which stage-2 files name) instead of the checkpoint's")
    args = p.parse_args(argv)
    out = destination(args.method, args.stage, args.root)
    if args.print_dest:
        print(out)
        return
    if args.checkpoint is None or args.card is None:
        p.error("give the checkpoint and --card (the card it trained on)")
    if args.int8 and not args.deploy_only:
        p.error("--int8 needs --deploy-only: a file that trains on keeps its actors in float16 (--int8-critics "
                "quantizes its critics)")
    if args.int8_critics and args.deploy_only:
        p.error("--int8-critics keeps the critics a --deploy-only file drops: give one of the two")
    if args.vae_from and args.stage != 1:
        p.error("--vae-from is for a stage-1 file (a stage-2 file names its stage-1 file's VAE by itself)")
    state = load_checkpoint(args.checkpoint, map_location="cpu")  # an int8 file is read back as float32
    if args.vae_from:  # read before the write below: it is usually the file being replaced
        state = keep_vae(state, load_checkpoint(args.vae_from, map_location="cpu"))
    out.parent.mkdir(parents=True, exist_ok=True)
    shipped = share_vae(strip(state, args.deploy_only))
    shipped = quantize_critics(shipped) if args.int8_critics else shipped
    atomic_save(quantize_int8(shipped) if args.int8 else shipped, out)
    manifest_path = out.parent / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    commit = args.git_commit or subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                               text=True).stdout.strip()
    manifest[f"stage{args.stage}"] = {
        "file": out.name, "format": state.get("format"), "iterations": int(state["iter"]),
        "env_steps": int(state["iter"]) * args.num_envs * args.steps_per_env, "num_envs": args.num_envs,
        "date": args.date or datetime.date.today().isoformat(), "git_commit": commit, "card": args.card,
        "size_bytes": out.stat().st_size, "deploy_only": args.deploy_only, "int8": args.int8,
        "int8_critics": args.int8_critics,
    }
    tau = state.get("tau", state.get("vae_tau"))  # MBC's gate threshold; a single-policy method has none
    if tau is not None:
        manifest[f"stage{args.stage}"]["tau"] = float(tau)
    if "blind_actor_from" in state:  # a spliced file (scripts/swap_blind_agent.py): its blind actor trained elsewhere
        manifest[f"stage{args.stage}"]["blind_actor_from"] = state["blind_actor_from"]
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    print(json.dumps(manifest[f"stage{args.stage}"]))


if __name__ == "__main__":
    main()
