"""Multi-GPU training, checked on the CPU with gloo: `torchrun --nproc_per_node=2 train.py --distributed`.

Stage 1 then stage 2 (from the stage-1 checkpoint), 2 ranks x 4 envs x 2 iterations each: after every update both
ranks hold identical networks, optimizer states, learning rates and tau while their envs (seed + rank) and rollouts
differ; rank 0 alone writes the run directory, TensorBoard events and checkpoints. This file is also the torchrun
worker (`python -m tests.test_distributed RECORD_DIR TRAIN_ARGS...`): train.py's main, recording every
save_checkpoint call (save_interval 1: right after each iteration's updates).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from mbc_rl import checkpoint as ckpt
from mbc_rl import distributed

REPO = Path(__file__).resolve().parents[1]
WORLD_SIZE = 2
TINY_TERRAIN = ["--set", "terrain.num_rows=2", "--set", "terrain.num_cols=4", "--set", "terrain.tile_size=4.0",
                "--set", "terrain.border_size=2.0", "--set", "terrain.platform_size=1.5"]
TORCHRUN_VARS = ("RANK", "LOCAL_RANK", "WORLD_SIZE", "LOCAL_WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")


# --- the torchrun worker ------------------------------------------------------------------------------------------
def digest(obj) -> str:
    """sha256 of a (nested) state dict: every key, tensor byte and scalar, in key order."""
    h = hashlib.sha256()

    def feed(x) -> None:
        if isinstance(x, torch.Tensor):
            h.update(str(x.dtype).encode() + str(tuple(x.shape)).encode())
            h.update(x.detach().cpu().contiguous().numpy().tobytes())
        elif isinstance(x, dict):
            for key in sorted(x, key=str):
                h.update(str(key).encode())
                feed(x[key])
        elif isinstance(x, (list, tuple)):
            for value in x:
                feed(value)
        else:
            h.update(repr(x).encode())

    feed(obj)
    return h.hexdigest()


def snapshot(runner, path: str | None) -> dict:
    """What must agree (networks, optimizers, rates, tau) and what must not (envs, rollouts) between ranks."""
    from mbc_rl.runners.multi_agent_runner import MultiAgentRunner

    stage2 = isinstance(runner, MultiAgentRunner)
    agents = {"blind": runner.alg, **({"percep": runner.percep_alg} if stage2 else {})}
    nets = {"vae": digest(runner.vae.state_dict())}
    optimizers = {"blind/history_encoder": digest(runner.alg.history_encoder_optimizer.state_dict()),
                  "blind/estimator": digest(runner.alg.estimator_optimizer.state_dict())}
    if not stage2:
        optimizers["vae"] = digest(runner.vae_trainer.optimizer.state_dict())
    rates, rollouts = {}, {}
    for name, alg in agents.items():
        nets[f"{name}/actor"] = digest(alg.actor.state_dict())
        nets[f"{name}/critic"] = digest(alg.critic.state_dict())
        optimizers[f"{name}/ppo"] = digest(alg.optimizer.state_dict())
        rates[name] = [alg.learning_rate] + [group["lr"] for group in alg.optimizer.param_groups]
        rollouts[name] = digest([alg.storage.observations["proprio"], alg.storage.rewards])
    trainer = runner.vae_trainer
    with torch.no_grad():  # this rank's own held-out maximum (tau must be the max over all ranks')
        local_max = runner.vae.reconstruction_error(trainer.buffer[: trainer.buffer_count]).max().item() \
            if trainer.buffer_count and not stage2 else None
    return {"rank": runner.gpu_global_rank, "world_size": runner.gpu_world_size,
            "iteration": runner.current_learning_iteration, "path": path, "writer": runner.logger.writer is not None,
            "nets": nets, "optimizers": optimizers, "rates": rates, "rollouts": rollouts,
            "tau": runner.gate.tau if stage2 else trainer.tau, "local_max": local_max, "env_seed": runner.env.cfg.seed}


def worker(record_dir: Path, train_args: list[str]) -> None:
    import train
    from mbc_rl.runners.roa_runner import RoaRunner

    records: list[dict] = []

    def recorded(save_checkpoint):
        def wrapper(runner):
            path = save_checkpoint(runner)
            records.append(snapshot(runner, path))
            return path
        return wrapper

    RoaRunner.save_checkpoint = recorded(RoaRunner.save_checkpoint)  # both stages' (MultiAgentRunner inherits it)
    train.main(train_args)
    (record_dir / f"rank{os.environ['RANK']}.json").write_text(json.dumps(records))


# --- the two-rank runs --------------------------------------------------------------------------------------------
def torchrun(tmp_path: Path, name: str, *train_args: str) -> tuple[list[list[dict]], str]:
    """train.py on 2 gloo ranks; each rank's records (in rank order) and the console output."""
    record_dir = tmp_path / name
    record_dir.mkdir()
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={WORLD_SIZE}",
           "-m", "tests.test_distributed", str(record_dir), "--task", "go2_mbc", "--num-envs", "4", "--device", "cpu",
           "--log-dir", str(tmp_path / "logs"), "--distributed", "--max-iterations", "2",
           "--train-set", "runner.save_interval=1", *TINY_TERRAIN, *train_args]
    env = {k: v for k, v in os.environ.items() if k not in TORCHRUN_VARS}
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    records = [json.loads((record_dir / f"rank{r}.json").read_text()) for r in range(WORLD_SIZE)]
    return records, done.stdout


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    assert dist.is_gloo_available(), "the CPU multi-GPU tests need torch's gloo backend"
    tmp_path = tmp_path_factory.mktemp("distributed")
    stage1, out1 = torchrun(tmp_path, "stage1", "--stage", "1")
    (stage1_run,) = (tmp_path / "logs" / "go2_mbc").iterdir()
    # adaptive_lr: both agents' KL rule runs, so the perceptive agent's rate sync is exercised too
    stage2, out2 = torchrun(tmp_path, "stage2", "--stage", "2", "--stage1-checkpoint", str(stage1_run / "model_2.pt"),
                            "--train-set", "adaptive_lr=True")
    (stage2_run,) = (tmp_path / "logs" / "go2_mbc_stage2").iterdir()
    return {1: (stage1, out1, stage1_run), 2: (stage2, out2, stage2_run)}


@pytest.mark.parametrize("stage", [1, 2])
def test_both_ranks_hold_identical_networks_optimizers_rates_and_tau_after_every_update(runs, stage):
    (rank0, rank1), _, _ = runs[stage]
    assert [r["iteration"] for r in rank0] == [r["iteration"] for r in rank1] == [1, 2]
    for a, b in zip(rank0, rank1):
        assert (a["rank"], b["rank"], a["world_size"]) == (0, 1, WORLD_SIZE)
        assert a["nets"] == b["nets"], f"iteration {a['iteration']}"
        assert a["optimizers"] == b["optimizers"], f"iteration {a['iteration']}"
        assert a["rates"] == b["rates"] and a["tau"] == b["tau"] and a["tau"] is not None
    expected = {"blind/actor", "blind/critic", "vae"} | ({"percep/actor", "percep/critic"} if stage == 2 else set())
    assert set(rank0[0]["nets"]) == expected


@pytest.mark.parametrize("stage", [1, 2])
def test_ranks_simulate_their_own_envs_and_the_updates_move_the_networks(runs, stage):
    (rank0, rank1), _, _ = runs[stage]
    assert rank1[0]["env_seed"] == rank0[0]["env_seed"] + 1  # seed + rank
    for a, b in zip(rank0, rank1):
        assert all(a["rollouts"][k] != b["rollouts"][k] for k in a["rollouts"])  # different data, same weights
    first, second = rank0
    trained = ["blind/actor", "blind/critic"] + (["vae"] if stage == 1 else ["percep/actor", "percep/critic"])
    assert all(first["nets"][k] != second["nets"][k] for k in trained)
    if stage == 2:
        assert first["nets"]["vae"] == second["nets"]["vae"]  # frozen in stage 2


def test_tau_is_the_max_over_both_ranks_held_out_maps(runs):
    (rank0, rank1), _, run_dir = runs[1]
    for a, b in zip(rank0, rank1):
        assert a["local_max"] != b["local_max"]
        assert a["tau"] == max(a["local_max"], b["local_max"])
    assert ckpt.load_checkpoint(run_dir / "model_2.pt")["vae_tau"] == rank0[-1]["tau"]
    (stage2_rank0, _), _, _ = runs[2]
    assert stage2_rank0[0]["tau"] == rank0[-1]["tau"]  # stage 2 gates with the stage-1 tau on every rank


@pytest.mark.parametrize("stage", [1, 2])
def test_only_rank0_logs_and_writes_checkpoints(runs, stage):
    (rank0, rank1), out, run_dir = runs[stage]
    assert all(r["writer"] and r["path"] for r in rank0) and not any(r["writer"] or r["path"] for r in rank1)
    assert sorted(p.name for p in run_dir.glob("model_*.pt")) == ["model_1.pt", "model_2.pt"]
    assert len(list(run_dir.glob("events.out.tfevents.*"))) == 1
    assert (run_dir / "train_cfg.json").is_file() and (run_dir / "env_cfg.json").is_file()
    assert sum(line.startswith("[it ") for line in out.splitlines()) == 2  # one console line per iteration
    assert f"x {WORLD_SIZE} ranks (gloo)" in out
    state = ckpt.load_checkpoint(run_dir / "model_2.pt")
    saved = {"blind/actor": (state["blind"] if stage == 2 else state)["actor_state_dict"],
             "vae": state["vae_state_dict"]}
    if stage == 2:
        saved["percep/actor"] = state["percep"]["actor_state_dict"]
    assert {k: digest(v) for k, v in saved.items()} == {k: rank0[-1]["nets"][k] for k in saved}


# --- process-group setup and collectives without torchrun ---------------------------------------------------------
def test_backend_and_the_cuda_local_rank_check(monkeypatch):
    assert distributed.backend_for("cuda:3") == "nccl" and distributed.backend_for("cpu") == "gloo"
    for key in TORCHRUN_VARS:
        monkeypatch.delenv(key, raising=False)
    assert distributed.init_process_group("cpu") is None  # one process: rsl-rl's multi_gpu = None
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    for wrong in ("cuda:0", "cuda"):
        with pytest.raises(ValueError, match="local rank '1'"):
            distributed.init_process_group(wrong)
    assert not dist.is_initialized()


def test_train_py_needs_torchrun_for_distributed_and_distributed_under_torchrun(monkeypatch, capsys):
    import train

    for key in TORCHRUN_VARS:
        monkeypatch.delenv(key, raising=False)
    with pytest.raises(SystemExit):
        train.parse_args(["--distributed", "--device", "cpu"])
    assert "torchrun" in capsys.readouterr().err
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "1")
    with pytest.raises(SystemExit):
        train.parse_args(["--device", "cpu"])
    assert "--distributed" in capsys.readouterr().err
    assert train.parse_args(["--distributed", "--device", "cuda"]).device == "cuda:1"
    assert train.parse_args(["--distributed", "--device", "cpu"]).device == "cpu"


def _collectives(rank: int, store: str) -> None:
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=WORLD_SIZE)
    rows = torch.full((3 if rank == 0 else 1, 2), float(rank))
    gathered = distributed.all_gather_cat(rows)
    assert gathered.tolist() == [[0.0, 0.0]] * 3 + [[1.0, 1.0]]
    assert distributed.all_gather_cat(torch.zeros(0, 2) if rank else torch.ones(1, 2)).tolist() == [[1.0, 1.0]]
    assert distributed.all_gather_cat(torch.zeros(0)).numel() == 0
    assert distributed.from_rank0(f"run-{rank}") == "run-0"
    assert distributed.broadcast_float(0.1 + rank, "cpu") == 0.1
    assert distributed.all_reduce_mean(torch.tensor(float(rank))).item() == 0.5
    layer = torch.nn.Linear(2, 1)
    distributed.broadcast_module(layer)
    layer(torch.full((1, 2), float(rank + 1))).sum().backward()
    distributed.average_gradients(layer.parameters(), WORLD_SIZE)
    assert layer.weight.grad.tolist() == [[1.5, 1.5]] and layer.bias.grad.tolist() == [1.0]
    distributed.shutdown()


def test_collectives_on_two_gloo_processes(tmp_path):
    assert dist.is_gloo_available(), "the CPU multi-GPU tests need torch's gloo backend"
    mp.spawn(_collectives, args=(str(tmp_path / "store"),), nprocs=WORLD_SIZE, join=True)


if __name__ == "__main__":
    worker(Path(sys.argv[1]), sys.argv[2:])
