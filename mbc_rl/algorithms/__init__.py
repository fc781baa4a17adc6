"""Learning algorithms: ROA-PPO (the blind agent's PPO with the ROA terms)."""

from mbc_rl.algorithms.roa_ppo import RoaPPO

__all__ = ["RoaPPO"]
