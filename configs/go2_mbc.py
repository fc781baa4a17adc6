"""The paper's task: Go2 on the stage terrains with every randomization of the appendix on."""

from __future__ import annotations

from configs.env import LeggedEnvCfg
from configs.terrain import STAGE1_MIX, STAGE2_MIX, TerrainCfg

STAGE_MIXES = {1: STAGE1_MIX, 2: STAGE2_MIX}  # tables "Terrain Parameters and Proportion" (one per stage)


def env_cfg(stage: int = 1) -> LeggedEnvCfg:
    if stage not in STAGE_MIXES:
        raise ValueError(f"stage must be 1 or 2, got {stage}")
    cfg = LeggedEnvCfg()
    cfg.terrain = TerrainCfg(mix=dict(STAGE_MIXES[stage]))
    if stage == 2:
        cfg.heightmap_noise.enabled = True  # "with the height-map noise on" (table "Heightmap Domain Randomizations")
    return cfg


def train_cfg(stage: int = 1):
    from configs.train import train_cfg as paper_train_cfg  # the training tables live in configs/train.py

    return paper_train_cfg(stage=stage)
