"""Learning algorithms: the shared PPO core, ROA-PPO (blind agent), PerceptivePPO (perceptive agent), the gate."""

from mbc_rl.algorithms.perceptive_ppo import PerceptivePPO
from mbc_rl.algorithms.ppo_base import BasePPO
from mbc_rl.algorithms.roa_ppo import RoaPPO

__all__ = ["BasePPO", "PerceptivePPO", "RoaPPO"]
