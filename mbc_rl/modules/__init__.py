"""Networks: the ROA blind actor (with its history encoder and velocity estimator) and the height-map VAE."""

from mbc_rl.modules.heightmap_vae import HeightmapVAE, HeightmapVAETrainer
from mbc_rl.modules.roa_actor import HistoryEncoder, RoaActor, RoaDeployPolicy

__all__ = ["HeightmapVAE", "HeightmapVAETrainer", "HistoryEncoder", "RoaActor", "RoaDeployPolicy"]
