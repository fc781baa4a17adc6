"""Networks: the ROA blind actor (history encoder, velocity estimator), the perceptive actor, the height-map VAE and
the deploy modules."""

from mbc_rl.modules.heightmap_vae import HeightmapVAE, HeightmapVAETrainer
from mbc_rl.modules.perceptive_actor import PerceptiveActor, PerceptiveDeployPolicy
from mbc_rl.modules.roa_actor import HistoryEncoder, RoaActor, RoaDeployPolicy

__all__ = ["HeightmapVAE", "HeightmapVAETrainer", "HistoryEncoder", "PerceptiveActor", "PerceptiveDeployPolicy",
           "RoaActor", "RoaDeployPolicy"]
