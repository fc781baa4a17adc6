"""Checkpoint files: atomic writes, run/checkpoint lookup under logs/, and loading the stage-1 blind agent.

Layout: <log_root>/<experiment_name>/<YYYY-mm-dd_HH-MM-SS>[_<run_name>]/model_<k>.pt, k = completed iterations.
A checkpoint is a dict (format `CHECKPOINT_FORMAT`): rsl-rl PPO's keys (actor_state_dict, critic_state_dict,
optimizer_state_dict), ROA-PPO's optimizer states, the VAE (vae_config, vae_state_dict, vae_optimizer_state_dict,
vae_tau, vae_tau_paper, vae_tau_stats, vae_holdout_mask), iter, infos, train_cfg, obs_shapes, num_actions.
A stage-2 checkpoint (`MULTI_AGENT_FORMAT`) holds each agent's PPO keys under `blind` and `percep`, the frozen VAE,
tau, gate_mode and the stage-1 source (mbc_rl/runners/multi_agent_runner.py).
A comparison method's checkpoint (`POLICY_FORMAT`) holds rsl-rl PPO's keys of its one agent and `train_cfg['method']`
(mbc_rl/runners/policy_runner.py).
"""

from __future__ import annotations

import datetime
import hashlib
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict

from mbc_rl.modules.heightmap_vae import HeightmapVAE
from rsl_rl.models import MLPModel
from rsl_rl.utils import resolve_class

CHECKPOINT_FORMAT = "mbc-blind-v1"  # stage 1
MULTI_AGENT_FORMAT = "mbc-multi-agent-v1"  # stage 2
POLICY_FORMAT = "mbc-policy-v1"  # one PPO agent: the comparison methods (mbc_rl/methods.py)
_MODEL_FILE = re.compile(r"^model_(\d+)\.pt$")
REPO = Path(__file__).resolve().parents[1]  # a shipped file names another by its repo-relative path


def atomic_save(obj: dict, path: str | os.PathLike) -> Path:
    """torch.save to a temporary file in the same directory, fsync, then os.replace: readers see old or new."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device | None = None) -> dict:
    """Load a checkpoint dict (it holds configs and optimizer states, hence weights_only=False); int8 weights (a
    comparison row's shipped file, `quantize_int8`) come back as float32, and a VAE named by `vae_from` (a shipped
    stage-2 file's frozen VAE is its stage-1 file's: scripts/ship_policy.py) comes back as that file's
    `vae_state_dict`, checked against the fingerprint it shipped with (`vae_sha`, where the file has one)."""
    state = dequantize_int8(torch.load(path, map_location=map_location, weights_only=False))
    if isinstance(state, dict) and "vae_from" in state and "vae_state_dict" not in state:
        source = Path(state["vae_from"])
        source = source if source.is_file() else REPO / source  # repo-relative, wherever we run
        if not source.is_file():
            raise FileNotFoundError(f"the VAE of {path} is {state['vae_from']}'s, which is missing (fix: git checkout "
                                    f"-- {state['vae_from']})")
        vae = load_checkpoint(source, map_location)["vae_state_dict"]
        found = vae_fingerprint(vae) if "vae_sha" in state else None
        if found is not None and found != state["vae_sha"]:
            raise ValueError(f"the VAE of {path} is {state['vae_from']}'s, but that file now holds another VAE "
                             f"(fingerprint {found}, shipped with {state['vae_sha']}): it was replaced "
                             f"after {path} shipped (fix: git checkout -- {state['vae_from']}, and ship a fine-tune over "
                             f"it with scripts/ship_policy.py --vae-from {state['vae_from']}, which keeps this VAE)")
        state["vae_state_dict"] = vae
    return state


def vae_fingerprint(vae_state: dict) -> str:
    """A VAE's tensors (names, shapes, float16 values) hashed: what a `vae_from` link checks its source against."""
    h = hashlib.sha256()
    for k in sorted(vae_state):
        t = vae_state[k].detach().to("cpu", torch.float16).contiguous()
        h.update(f"{k}{tuple(t.shape)}".encode())
        h.update(t.view(torch.int16).numpy().tobytes())
    return h.hexdigest()[:16]


_INT8_KEYS = {"int8_rows", "scale"}  # one quantized matrix: int8 entries and a float16 scale per output row
_INT8_MIN_NUMEL = 1024  # smaller matrices (an output layer of 3 x 128) stay float16: they are not where the bytes are


def quantize_int8(obj):
    """Every float matrix of at least `_INT8_MIN_NUMEL` entries (the Linear weights) as symmetric int8 with one scale
    per output row: half a float16 file; the round-off is at most half a step, 1/254 of the row's largest weight."""
    if isinstance(obj, dict):
        return {k: quantize_int8(v) for k, v in obj.items()}
    if isinstance(obj, torch.Tensor) and obj.is_floating_point() and obj.dim() == 2 and obj.numel() >= _INT8_MIN_NUMEL:
        w = obj.detach().float().cpu()
        # float16's smallest normal as the floor: an all-zero row gets a real step, not 0/0
        scale = (w.abs().amax(dim=1, keepdim=True) / 127.0).to(torch.float16).clamp_min(torch.finfo(torch.float16).tiny)
        return {"int8_rows": torch.round(w / scale.float()).clamp(-127, 127).to(torch.int8), "scale": scale}
    return obj


def dequantize_int8(obj):
    """The inverse of `quantize_int8` (float32 matrices); anything else is returned as it is."""
    if isinstance(obj, dict):
        if obj.keys() == _INT8_KEYS:
            return obj["int8_rows"].float() * obj["scale"].float()
        return {k: dequantize_int8(v) for k, v in obj.items()}
    return obj


def new_run_dir(log_root: str | os.PathLike, experiment_name: str, run_name: str = "") -> Path:
    stamp = datetime.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    return Path(log_root) / experiment_name / (f"{stamp}_{run_name}" if run_name else stamp)


def checkpoints_in(run_dir: str | os.PathLike) -> list[tuple[int, Path]]:
    """(iteration, path) of every model_<k>.pt in a run directory, by iteration."""
    run_dir = Path(run_dir)
    found = [(int(m.group(1)), p) for p in run_dir.iterdir() if (m := _MODEL_FILE.match(p.name))] \
        if run_dir.is_dir() else []
    return sorted(found)


def latest_run_dir(log_root: str | os.PathLike, experiment_name: str, run_name: str | None = None) -> Path | None:
    """Newest run directory (by its timestamped name) holding a checkpoint, optionally only runs named run_name."""
    root = Path(log_root) / experiment_name
    if not root.is_dir():
        return None
    runs = [d for d in root.iterdir() if d.is_dir() and checkpoints_in(d)]
    if run_name:
        runs = [d for d in runs if d.name == run_name or d.name.endswith(f"_{run_name}")]
    return max(runs, key=lambda d: d.name, default=None)


def resolve_checkpoint(
    log_root: str | os.PathLike, experiment_name: str, checkpoint: str | None = None, run_name: str | None = None
) -> Path:
    """The checkpoint to resume: `checkpoint` as a file path, or as an iteration in the latest run, or the latest."""
    if checkpoint is not None and Path(checkpoint).is_file():
        return Path(checkpoint)
    run_dir = latest_run_dir(log_root, experiment_name, run_name)
    if run_dir is None:
        raise FileNotFoundError(f"no run with a checkpoint under {Path(log_root) / experiment_name}")
    found = checkpoints_in(run_dir)
    if checkpoint is None:
        return found[-1][1]
    if not checkpoint.isdigit():
        raise FileNotFoundError(f"checkpoint '{checkpoint}' is neither a file nor an iteration number")
    matches = [p for it, p in found if it == int(checkpoint)]
    if not matches:
        raise FileNotFoundError(f"no model_{checkpoint}.pt in {run_dir} (have {[it for it, _ in found]})")
    return matches[0]


def zero_obs(obs_shapes: dict[str, tuple], device: str | torch.device) -> TensorDict:
    """A one-row TensorDict of zeros with the saved observation groups: enough to build the networks."""
    return TensorDict({k: torch.zeros(1, *shape, device=device) for k, shape in obs_shapes.items()}, batch_size=[1],
                      device=device)


def build_actor(agent_cfg: dict, obs: TensorDict, num_actions: int, device: str | torch.device, **extra):
    """One agent's actor as its rsl-rl dict (`actor`, `obs_groups`) describes it; `extra` overrides its settings."""
    actor_class, actor_cfg = resolve_class(agent_cfg["actor"])
    return actor_class(obs, agent_cfg["obs_groups"], "actor", num_actions, **{**actor_cfg, **extra}).to(device)


@dataclass
class BlindAgent:
    """The stage-1 artifacts stage 2 starts from."""

    actor: torch.nn.Module  # RoaActor: z_priv / z_hist, v_hat, backbone; `use_history_latent()` for deploy
    critic: MLPModel  # value of the global state [o_t, v_t, e_t, h_t, a_percep, a_blind]
    vae: HeightmapVAE  # frozen (eval, no grad)
    tau: float  # max held-out reconstruction error measured at the end of stage 1
    tau_paper: float  # the paper's quoted threshold (0.08), for comparison
    iteration: int  # completed stage-1 iterations
    train_cfg: dict  # the rsl-rl dict stage 1 trained with
    state: dict  # the raw checkpoint (optimizer states for a warm start)


def load_blind_agent(path: str | os.PathLike, device: str | torch.device = "cpu") -> BlindAgent:
    """Rebuild the stage-1 actor, critic and frozen VAE from a checkpoint, without an env."""
    state = load_checkpoint(path, map_location=device)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint (format {state.get('format')!r})")
    if state["vae_tau"] is None:
        raise ValueError(f"{path} has no tau: stage 1 never measured held-out maps")
    cfg, obs = state["train_cfg"], zero_obs(state["obs_shapes"], device)
    actor = build_actor(cfg, obs, state["num_actions"], device)
    critic_class, critic_cfg = resolve_class(cfg["critic"])
    critic = critic_class(obs, cfg["obs_groups"], "critic", 1, **critic_cfg).to(device)
    actor.load_state_dict(state["actor_state_dict"])
    critic.load_state_dict(state["critic_state_dict"])
    return BlindAgent(actor=actor, critic=critic, vae=HeightmapVAE.from_state(state, device).freeze(),
                      tau=float(state["vae_tau"]), tau_paper=float(state["vae_tau_paper"]), iteration=state["iter"],
                      train_cfg=cfg, state=state)


def action_noise_std(arg: str | None, checkpoint: str | os.PathLike, device: str | torch.device) -> torch.Tensor | None:
    """A script's --noise-std: None (deterministic), a number, or `train`: a stage-1 checkpoint's learned per-joint
    std (the noise its training rollouts act with)."""
    if arg is None:
        return None
    if arg != "train":
        try:
            std = float(arg)
        except ValueError:
            raise ValueError(f"--noise-std must be 'train' or a number, got {arg!r}") from None
        if std < 0.0:
            raise ValueError(f"--noise-std must be >= 0, got {std}")
        return torch.tensor(std, device=device)
    state = load_checkpoint(checkpoint, map_location=device)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"--noise-std train reads a stage-1 checkpoint's std; {checkpoint} is {state.get('format')!r} "
                         "(fix: pass a number)")
    return state["actor_state_dict"]["distribution.std_param"].to(device)
