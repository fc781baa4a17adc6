"""Runners: PolicyRunner holds the loop (one PPO agent: the comparison methods), RoaRunner trains stage 1 (blind agent
+ height-map VAE), MultiAgentRunner stage 2."""

from mbc_rl.runners.multi_agent_runner import MultiAgentRunner
from mbc_rl.runners.policy_runner import PolicyRunner
from mbc_rl.runners.roa_runner import RoaRunner

__all__ = ["MultiAgentRunner", "PolicyRunner", "RoaRunner"]
