"""Train the MBC agents, or one of the paper's comparison methods (--method; mbc_rl/methods.py).

    python train.py --task go2_mbc --stage 1 --num-envs 4096 --device cuda:0
    python train.py --task go2_mbc --stage 1 --resume                 # latest run, latest checkpoint
    python train.py --task go2_mbc --stage 1 --resume --checkpoint 500  # or a path to a model_<k>.pt
    python train.py --task go2_mbc --stage 2                          # from the latest stage-1 checkpoint
    python train.py --task go2_mbc --stage 2 --stage1-checkpoint logs/go2_mbc/<run>/model_10000.pt
    python train.py --task go2_mbc --stage 2 --resume
    python train.py --task go2_mbc --stage 2 --init-weights resources/policies/go2_mbc/stage2.pt  # go on from shipped
    torchrun --standalone --nproc_per_node=4 train.py --task go2_mbc --stage 1 --distributed   # one GPU per rank
    python train.py --method baseline                                 # a rival: baseline, mlith, dual_history
    python train.py --method rma --stage 1; python train.py --method rma --stage 2   # RMA's two phases
    python train.py --method mbc_no_reg                               # an ablation's stage 2, from MBC's stage 1

Runs go to <log-dir>/<experiment>/<date>_<run-name>/ (TensorBoard events, model_<k>.pt, configs); the experiment
is go2_mbc for stage 1 and go2_mbc_stage2 for stage 2 (another method: go2_<method>[_stage2]). --resume continues the chosen run in its own directory.
--max-iterations counts the iterations of this call.
--distributed (under torchrun): rank r simulates --num-envs envs on cuda:<local rank> with seed + r; the networks stay
identical on every rank (gradients averaged); rank 0 alone writes the run directory, logs and checkpoints.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import random
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from configs.overrides import apply_overrides, parse_set_args
from mbc_rl.checkpoint import CHECKPOINT_FORMAT, MULTI_AGENT_FORMAT, POLICY_FORMAT, load_checkpoint, new_run_dir, \
    resolve_checkpoint
from mbc_rl.methods import METHODS, get_method
from mbc_rl.runners.multi_agent_runner import MultiAgentRunner
from mbc_rl.runners.policy_runner import PolicyRunner
from mbc_rl.runners.roa_runner import RoaRunner
from mbc_rl.runners.stage1_handoff import adopt_architecture, needs_stage1, resolve_stage1_checkpoint


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="go2_mbc", help="a registered task (envs.list_tasks())")
    p.add_argument("--method", default="mbc", choices=list(METHODS), metavar="NAME",
                   help="what to train: " + ", ".join(METHODS) + " (default mbc)")
    p.add_argument("--stage", type=int, default=None, choices=sorted(STAGES),
                   help="training stage; default the method's first (mbc and rma: 1, the ablations: 2)")
    p.add_argument("--num-envs", type=int, default=None, help="default: the training config's (4096)")
    p.add_argument("--device", default=None,
                   help="default: cuda (cuda:<local rank> with --distributed) if available, else cpu")
    p.add_argument("--max-iterations", type=int, default=None, help="iterations to run now; default: the config's")
    p.add_argument("--seed", type=int, default=None, help="default: the training config's")
    p.add_argument("--run-name", default="", help="suffix of the run directory; with --resume, picks the run")
    p.add_argument("--log-dir", default="logs", help="root of the run directories")
    p.add_argument("--resume", action="store_true", help="continue a run: iterations, weights, optimizers, VAE")
    p.add_argument("--checkpoint", default=None, help="with --resume: a model_<k>.pt path or an iteration k")
    p.add_argument("--init-weights", default=None, metavar="PATH",
                   help="new run: start the networks and VAE from a (weights-only) file of the same stage, "
                        "e.g. resources/policies/go2_mbc/stage<k>.pt; fresh optimizers")
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE",
                   help="env config override, e.g. --set terrain.num_rows=2 (repeatable)")
    p.add_argument("--train-set", action="append", default=[], metavar="KEY=VALUE",
                   help="training config override, e.g. --train-set runner.save_interval=50 (repeatable)")
    p.add_argument("--stage1-checkpoint", default=None, metavar="PATH",
                   help="stage 2: the stage-1 model_<k>.pt (or run directory) to start from (rma: its phase 1's); "
                        "default: the latest")
    p.add_argument("--distributed", action="store_true",
                   help="multi-GPU under torchrun: one process per GPU, gradients averaged (NCCL; gloo on the CPU)")
    args = p.parse_args(argv)
    method = get_method(args.method)
    args.stage = method.stages[0] if args.stage is None else args.stage
    if args.stage not in method.stages:
        p.error(f"--method {args.method} trains --stage {' or '.join(map(str, method.stages))}, not {args.stage}"
                + (" (its stage 1 is mbc's: python train.py --method mbc --stage 1)" if method.family == "mbc" else ""))
    world_size = int(os.getenv("WORLD_SIZE", "1"))
    if args.distributed and "LOCAL_RANK" not in os.environ:
        p.error("--distributed runs under torchrun: torchrun --nproc_per_node=N train.py ... --distributed")
    if not args.distributed and world_size > 1:
        p.error(f"launched as one of {world_size} processes (WORLD_SIZE): add --distributed")
    args.device = resolve_device(args.device, args.distributed)
    if args.checkpoint is not None and not args.resume:
        p.error("--checkpoint selects what --resume continues: add --resume")
    if args.stage1_checkpoint is not None and (args.stage != 2 or args.resume):
        p.error("--stage1-checkpoint starts a new stage-2 run (a resumed run continues from its own checkpoint)")
    if args.init_weights is not None and (args.resume or args.stage1_checkpoint is not None):
        p.error("--init-weights starts a new run from a file's networks: drop --resume / --stage1-checkpoint")
    if args.init_weights is not None and not Path(args.init_weights).is_file():
        p.error(f"--init-weights {args.init_weights}: no such file (the shipped ones: resources/policies/go2_mbc/)")
    return args


def resolve_device(device: str | None, distributed: bool) -> str:
    """None -> cuda or cpu; a bare "cuda" -> cuda:<local rank> (rank 0 outside torchrun)."""
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda":
        return f"cuda:{int(os.getenv('LOCAL_RANK', '0')) if distributed else 0}"
    return device


def say(message: str) -> None:
    """Print on rank 0 only (every rank runs the same lines)."""
    from mbc_rl.distributed import global_rank

    if global_rank() == 0:
        print(message, flush=True)


def ranks_note(runner) -> str:
    """The console's note on the ranks under torchrun (empty on one process)."""
    if not runner.is_distributed:
        return ""
    from mbc_rl.distributed import backend_for

    return f" per rank x {runner.gpu_world_size} ranks ({backend_for(runner.device)})"


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def write_json(path: Path, obj) -> None:
    from mbc_rl.distributed import global_rank

    if global_rank() != 0:  # one run directory, written by rank 0
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, default=str))


def load_init_weights(path: str, expected_format: str, stage: int, fix: str, device: str) -> dict:
    """The --init-weights file (read once, onto the runner's device), or a clear error when it is another stage's."""
    init = load_checkpoint(path, map_location=device)
    if init.get("format") != expected_format:
        raise SystemExit(f"[train] {path} is not a stage-{stage} file (format {init.get('format')!r}): {fix}")
    return init


# --- what differs between the stages: the runner, the file format and where a new run starts --------------------------
def start_stage1(args: argparse.Namespace, cfg, train_dict: dict, loaded: dict | None) -> dict:
    """Stage 1 starts from scratch (or the file read): no runner arguments."""
    return {}


def start_stage2(args: argparse.Namespace, cfg, train_dict: dict, loaded: dict | None) -> dict:
    """A file read (resume, --init-weights) gives the networks' shapes; a new run starts from a stage-1 checkpoint,
    found before the env is built, so a missing one fails fast."""
    if loaded is not None:
        adopt_architecture(train_dict, loaded)
        return {}
    if not needs_stage1(train_dict):
        return {}
    try:
        return {"stage1_checkpoint": resolve_stage1_checkpoint(args.log_dir, cfg.stage1_experiment_name,
                                                               args.stage1_checkpoint)}
    except (FileNotFoundError, ValueError) as error:
        raise SystemExit(f"[train] {error}") from None


def start_policy(args: argparse.Namespace, cfg, train_dict: dict, loaded: dict | None) -> dict:
    """A comparison method's run: from scratch, or (RMA's phase 2) from its phase 1's latest checkpoint."""
    if loaded is not None or cfg.phase1_experiment_name is None:
        return {}
    try:
        return {"init_checkpoint": resolve_stage1_checkpoint(
            args.log_dir, cfg.phase1_experiment_name, args.stage1_checkpoint, fmt=POLICY_FORMAT,
            train_command=f"python train.py --method {args.method} --stage 1")}
    except (FileNotFoundError, ValueError) as error:
        raise SystemExit(f"[train] {error}") from None


@dataclass(frozen=True)
class Stage:
    runner: type
    format: str  # of its checkpoints and --init-weights files
    other_file_fix: str  # the hint when --init-weights names the other stage's file
    start: Callable[..., dict]  # (args, cfg, train_dict, loaded) -> extra runner arguments
    note: Callable[[object], str]  # the console's note on what the runner starts from
    summary: Callable[[object], str]  # the console's note at the end


STAGES: dict[int, Stage] = {
    1: Stage(RoaRunner, CHECKPOINT_FORMAT, "a stage-2 file goes on with --stage 2 --init-weights PATH", start_stage1,
             note=lambda runner: "",
             summary=lambda runner: f"; tau {runner.vae_trainer.tau} (paper {runner.vae_trainer.tau_paper})"),
    2: Stage(MultiAgentRunner, MULTI_AGENT_FORMAT,
             "stage 2 starts from a stage-1 file with --stage1-checkpoint PATH instead", start_stage2,
             note=lambda r: f", blind agent from {r.stage1_info.get('checkpoint') or r.cfg['blind_init']}, gate "
                            f"{r.gate.mode} tau {r.gate.tau}",
             summary=lambda runner: ""),
}
POLICY_STAGE = Stage(PolicyRunner, POLICY_FORMAT, "--init-weights takes a file of the same --method", start_policy,
                     note=lambda r: f", from {r.initialized_from}" if r.initialized_from else "",
                     summary=lambda runner: "")
# weights (e.g. the shipped fp16 files) without optimizer states; the iteration count, and with it the ROA ramp and
# the history-encoder cadence, carries on from the file's; the curriculum starts afresh
INIT_WEIGHTS = {"actor": True, "critic": True, "vae": True, "iteration": True, "optimizer": False}


def run(args: argparse.Namespace, cfg) -> Path:
    """One stage's run: stage 1, the ROA blind agent and the height-map VAE (RoaRunner); stage 2, the stage-1 blind
    agent and a new perceptive agent (MultiAgentRunner); a comparison method's policy (PolicyRunner). The stage's
    terrains and sensors: the task's env config, with the method's changes."""
    import envs
    from mbc_rl.distributed import from_rank0, global_rank

    method = get_method(args.method)
    stage = STAGES[args.stage] if method.family == "mbc" else POLICY_STAGE
    loaded = None
    if args.init_weights:  # the wrong stage's file fails before the env is built
        loaded = load_init_weights(args.init_weights, stage.format, args.stage, stage.other_file_fix, args.device)
    cfg.seed = cfg.seed if args.seed is None else args.seed
    rank = global_rank()
    seed_everything(cfg.seed + rank)  # each rank its own envs and samples; the networks come from rank 0
    num_envs = args.num_envs or cfg.runner.num_envs
    train_dict = {**cfg.to_rsl_rl_dict(run_name=args.run_name), "method": method.name}
    checkpoint = None
    if args.resume:
        checkpoint = resolve_checkpoint(args.log_dir, cfg.runner.experiment_name, args.checkpoint,
                                        run_name=args.run_name or None)
        loaded = load_checkpoint(checkpoint, map_location=args.device)  # read once: its architecture, then its state
        log_dir = checkpoint.parent
    else:
        log_dir = new_run_dir(args.log_dir, cfg.runner.experiment_name, args.run_name)
    runner_args = stage.start(args, cfg, train_dict, loaded)
    checkpoint, runner_args, log_dir = from_rank0((checkpoint, runner_args, log_dir))  # one run directory: rank 0's
    env_overrides = {"seed": cfg.seed + rank, **method.env_overrides(cfg), **parse_set_args(args.env_set)}
    env = envs.make_env(args.task, num_envs=num_envs, device=args.device, stage=method.env_stage(args.stage, cfg),
                        **env_overrides)
    runner = stage.runner(env, train_dict, log_dir=str(log_dir), device=args.device, **runner_args)
    runner.add_git_repo_to_log(__file__)
    if checkpoint is not None:
        runner.load_state(loaded, str(checkpoint))
        say(f"[train] resumed {checkpoint} at iteration {runner.current_learning_iteration}")
    elif args.init_weights:
        runner.load_state(loaded, args.init_weights, load_cfg=INIT_WEIGHTS)
        say(f"[train] networks from {args.init_weights} (iteration {runner.current_learning_iteration}), "
            "fresh optimizers")
    tag = f"_{runner.current_learning_iteration}" if checkpoint is not None else ""
    write_json(log_dir / f"train_cfg{tag}.json", {"args": vars(args), "train": train_dict})
    write_json(log_dir / f"env_cfg{tag}.json", dataclasses.asdict(env.cfg) if dataclasses.is_dataclass(env.cfg)
               else env.cfg)
    say(f"[train] {'' if method.name == 'mbc' else f'method {method.name}, '}stage {args.stage}, task {args.task}, {num_envs} envs on {args.device}{ranks_note(runner)}"
        f"{stage.note(runner)}, logs in {log_dir}")
    runner.learn(args.max_iterations or cfg.runner.max_iterations, init_at_random_ep_len=True)
    say(f"[train] done at iteration {runner.current_learning_iteration}{stage.summary(runner)}")
    return log_dir


def main(argv: list[str] | None = None) -> Path:
    args = parse_args(argv)
    from mbc_rl import distributed

    if args.distributed:  # joined before the run directory is chosen: rank 0 names it for every rank
        distributed.init_process_group(args.device)
    cfg = get_method(args.method).train_cfg(args.task, args.stage)
    apply_overrides(cfg, parse_set_args(args.train_set))
    log_dir = run(args, cfg)
    distributed.shutdown()
    return log_dir


if __name__ == "__main__":
    main()
