"""Runners: RoaRunner trains stage 1 (blind agent + height-map VAE) and holds the loop; MultiAgentRunner, stage 2."""

from mbc_rl.runners.multi_agent_runner import MultiAgentRunner
from mbc_rl.runners.roa_runner import RoaRunner

__all__ = ["MultiAgentRunner", "RoaRunner"]
