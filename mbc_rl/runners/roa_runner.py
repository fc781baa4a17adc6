"""Stage 1 ("Blind Pretrain"): the ROA blind agent and the height-map VAE trained together, on the loop every runner
shares (mbc_rl/runners/policy_runner.py); stage 2 (MultiAgentRunner) subclasses this one.

What stage 1 adds to the loop: `begin_iteration` sets z_priv, or z_hist every `history_encoder_interval` iterations
(RoaPPO); `update` trains the VAE on the rollout's height maps, then ROA-PPO; every save measures tau on the
held-out maps. Under torchrun the VAE's gradients and tau are averaged / reduced over the ranks too.
"""

from __future__ import annotations

from mbc_rl.algorithms.roa_ppo import RoaPPO
from mbc_rl.checkpoint import CHECKPOINT_FORMAT
from mbc_rl.distributed import broadcast_module
from mbc_rl.modules.heightmap_vae import HeightmapVAE, HeightmapVAETrainer
from mbc_rl.runners.policy_runner import PolicyRunner
from rsl_rl.env import VecEnv


class RoaRunner(PolicyRunner):
    """PolicyRunner for ROA-PPO + the height-map VAE; `current_learning_iteration` counts completed iterations."""

    alg: RoaPPO
    ALGORITHM = RoaPPO
    FORMAT = CHECKPOINT_FORMAT  # what save writes and load_state accepts

    def __init__(self, env: VecEnv, train_cfg: dict, log_dir: str | None = None, device: str = "cpu") -> None:
        super().__init__(env, train_cfg, log_dir, device)
        obs = self.env.get_observations()
        vae_cfg = self.cfg["vae"]
        self.heightmap_key = vae_cfg["heightmap_key"]
        self.vae = HeightmapVAE(obs[self.heightmap_key].shape[-1], **vae_cfg["model"]).to(self.device)
        self.vae_trainer = HeightmapVAETrainer(self.vae, self.env.num_envs, self.device, **vae_cfg["trainer"],
                                               multi_gpu_cfg=self.cfg["multi_gpu"],
                                               grid=getattr(self.env, "heightmap_grid", None))

    def broadcast_parameters(self) -> None:
        """Rank 0's networks on every rank before training: the agents and the VAE."""
        super().broadcast_parameters()
        broadcast_module(self.vae)

    def update(self) -> dict[str, float]:
        # The VAE reads the rollout's maps before the PPO update recycles the storage
        loss_dict = self.vae_trainer.update(self.alg.storage.observations[self.heightmap_key])
        loss_dict.update(self.alg.update())
        return loss_dict

    # --- checkpoints ------------------------------------------------------------------------------------------------
    def prepare_checkpoint(self) -> None:
        """tau is a collective over the ranks' held-out maps: every rank measures it before a save."""
        self.measure_tau()

    def measure_tau(self) -> None:
        """tau = the largest held-out reconstruction error now, logged beside the paper's."""
        self.vae_trainer.compute_tau()
        stats = self.vae_trainer.tau_stats
        if stats:
            self._log_scalars(self.current_learning_iteration - 1, {
                "VAE/tau": stats["tau"], "VAE/tau_paper": self.vae_trainer.tau_paper,
                "VAE/holdout_error_mean": stats["holdout_mean"], "VAE/holdout_error_p99": stats["holdout_p99"],
                **({"VAE/edge_tau": stats["edge_tau"]} if "edge_tau" in stats else {}),
            })

    def checkpoint_state(self) -> dict:
        """The stage's own checkpoint keys: rsl-rl PPO's and ROA-PPO's, the VAE, its optimizer and tau."""
        return {**self.alg.save(), **self.vae_trainer.state_dict()}

    def restore_state(self, loaded: dict, source: str, load_cfg: dict | None, strict: bool) -> bool:
        """The agents and the VAE from `checkpoint_state`'s keys; True where the saved iteration count applies."""
        load_iteration = self.alg.load(loaded, load_cfg, strict)
        if load_cfg is None or load_cfg.get("vae"):
            self.vae_trainer.load_state_dict(loaded, load_optimizer=load_cfg is None or bool(load_cfg.get("optimizer")))
        return load_iteration
