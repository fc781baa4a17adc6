"""Flat ground, for quick checks of the robot, the PD loop and the learners."""

from __future__ import annotations

from configs.env import LeggedEnvCfg
from configs.terrain import TerrainCfg


def env_cfg(stage: int = 1) -> LeggedEnvCfg:
    cfg = LeggedEnvCfg()
    cfg.terrain = TerrainCfg(type="plane")
    return cfg


def train_cfg(stage: int = 1):
    from configs.train import train_cfg as paper_train_cfg

    return paper_train_cfg(stage=stage)
