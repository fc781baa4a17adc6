"""Runners: RoaRunner trains stage 1 (blind agent + height-map VAE)."""

from mbc_rl.runners.roa_runner import AgentActionObs, RoaRunner

__all__ = ["AgentActionObs", "RoaRunner"]
