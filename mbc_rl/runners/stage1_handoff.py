"""Where a stage-2 run starts: which stage-1 checkpoint, and the network shapes a checkpoint's weights need."""

from __future__ import annotations

import copy
import os
from pathlib import Path

from mbc_rl.checkpoint import CHECKPOINT_FORMAT, MULTI_AGENT_FORMAT, checkpoints_in, load_checkpoint, \
    resolve_checkpoint

ARCHITECTURE_KEYS = ("obs_groups", "actor", "critic")


def needs_stage1(train_cfg: dict) -> bool:
    """A stage-1 checkpoint is needed for a pretrained blind agent or for the VAE gate."""
    return train_cfg["blind_init"] == "pretrained" or train_cfg["gate"]["mode"] == "vae"


def resolve_stage1_checkpoint(log_root: str | os.PathLike, experiment_name: str, given: str | None = None,
                              fmt: str = CHECKPOINT_FORMAT, train_command: str = "python train.py --task go2_mbc "
                              "--stage 1") -> Path:
    """`given` (a model_<k>.pt or a run directory: its latest) or the latest stage-1 checkpoint; format checked
    (`fmt`: a method's phase-1 file format; `train_command`: what writes one)."""
    if given is None:
        try:
            path = resolve_checkpoint(log_root, experiment_name)
        except FileNotFoundError:
            raise FileNotFoundError(
                f"no stage-1 checkpoint under {Path(log_root) / experiment_name}: train stage 1 first "
                f"({train_command} --log-dir {log_root}) or pass --stage1-checkpoint PATH"
            ) from None
    elif Path(given).is_dir():
        found = checkpoints_in(given)
        if not found:
            raise FileNotFoundError(f"--stage1-checkpoint {given}: the directory holds no model_<k>.pt")
        path = found[-1][1]
    elif Path(given).is_file():
        path = Path(given)
    else:
        raise FileNotFoundError(f"--stage1-checkpoint {given}: no such file or directory")
    found_fmt = load_checkpoint(path, map_location="cpu").get("format")
    if found_fmt != fmt:
        raise ValueError(f"{path} is not a stage-1 checkpoint ({fmt}, got {found_fmt!r}); "
                         f"pass a model_<k>.pt written by `{train_command}`")
    return path


def _adopt(own: dict, saved: dict) -> None:
    """One agent's shapes from `saved`; its action noise (`distribution_cfg`: init_std, std_range) stays the run's
    own, a training choice (--train-set percep_policy.max_std) that the std parameter's shape does not depend on."""
    noise = copy.deepcopy(own["actor"].get("distribution_cfg"))
    own.update({key: copy.deepcopy(saved[key]) for key in ARCHITECTURE_KEYS})
    if noise is not None:
        own["actor"]["distribution_cfg"] = noise


def adopt_architecture(train_cfg: dict, state: dict) -> dict:
    """Take the network shapes from a checkpoint so its weights load: a stage-1 one gives the VAE (and the blind
    agent's actor, critic and obs groups when it is pretrained); a stage-2 one (resume) gives everything."""
    saved = state["train_cfg"]
    if state.get("format") == CHECKPOINT_FORMAT:
        if train_cfg["blind_init"] == "pretrained":
            _adopt(train_cfg, saved)
    elif state.get("format") == MULTI_AGENT_FORMAT:
        _adopt(train_cfg, saved)
        _adopt(train_cfg["percep"], saved["percep"])
    else:
        raise ValueError(f"unknown checkpoint format {state.get('format')!r}")
    vae_config = state["vae_config"]
    train_cfg["vae"]["model"] = {key: copy.deepcopy(vae_config[key]) for key in ("latent_dim", "hidden_dims",
                                                                                  "activation")}
    return train_cfg
