"""Height-map VAE: memorizes the stage-1 terrains so stage 2 can tell familiar ground from new ground.

The paper ("VAE & Perception Cooperation Constraint Regularization") trains a VAE on the height maps the blind
agent sees in stage 1, then takes tau = the largest reconstruction error E_i = mean_j (h_hat_ij - h_ij)^2 on stage-1
terrain. In stage 2 the VAE is frozen and E_i <= tau marks a map as familiar.

`HeightmapVAE` is the network; `HeightmapVAETrainer` trains it from each rollout's height maps and measures tau on
envs it never trains on (a fixed random subset: "held-out" maps from the same terrain mix). On several ranks
(`multi_gpu_cfg`, rsl-rl's dict) every step averages the gradients over the ranks and tau is the max over all ranks'
held-out maps, so every rank holds the same VAE and the same tau. Beside tau the trainer measures edge_tau, the
largest tallest-edge D_i (mbc_rl/modules/heightmap_edges.py) over the same held-out maps: the gate's second test.
"""

from __future__ import annotations


import torch
import torch.nn as nn

from mbc_rl.distributed import all_gather_cat, average_gradients
from mbc_rl.modules.heightmap_edges import tallest_edge
from mbc_rl.optim import make_optimizer
from rsl_rl.modules import MLP


class HeightmapVAE(nn.Module):
    """MLP encoder h -> (mu, log_var), MLP decoder z -> h_hat (table "Network Architecture": hidden 512, latent 36)."""

    def __init__(
        self, input_dim: int, latent_dim: int = 36, hidden_dims: tuple[int, ...] | list[int] = (512,),
        activation: str = "elu",
    ) -> None:
        super().__init__()
        self.config = {"input_dim": input_dim, "latent_dim": latent_dim, "hidden_dims": list(hidden_dims),
                       "activation": activation}
        self.latent_dim = latent_dim
        self.encoder = MLP(input_dim, 2 * latent_dim, hidden_dims, activation)
        self.decoder = MLP(latent_dim, input_dim, list(reversed(hidden_dims)), activation)

    def encode(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, log_var = self.encoder(h).chunk(2, dim=-1)
        return mu, log_var.clamp(-12.0, 6.0)  # keeps exp(log_var) finite early in training

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        return self.decoder(z)

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reconstruction from a reparameterized sample (the training path), with the posterior's parameters."""
        mu, log_var = self.encode(h)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * log_var)
        return self.decode(z), mu, log_var

    def loss(self, h: torch.Tensor, kl_weight: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(total, reconstruction, kl): mean squared error per point plus kl_weight x KL per map (nats)."""
        h_hat, mu, log_var = self(h)
        recon = (h_hat - h).pow(2).mean()
        kl = (-0.5 * (1.0 + log_var - mu.pow(2) - log_var.exp()).sum(dim=-1)).mean()
        return recon + kl_weight * kl, recon, kl

    def reconstruction_error(self, h: torch.Tensor) -> torch.Tensor:
        """E_i = mean_j (h_hat_ij - h_ij)^2 per map [N], decoding the posterior mean (deterministic)."""
        mu, _ = self.encode(h)
        return (self.decode(mu) - h).pow(2).mean(dim=-1)

    def freeze(self) -> HeightmapVAE:
        """Stage 2: the VAE is a fixed familiarity test, never trained again."""
        self.eval()
        self.requires_grad_(False)
        return self

    @classmethod
    def from_state(cls, state: dict, device: str | torch.device = "cpu") -> HeightmapVAE:
        """Rebuild from a checkpoint dict (keys `vae_config`, `vae_state_dict`; `mbc_rl.checkpoint.load_checkpoint`
        fills the latter in for a file that names its stage-1 file's VAE, `vae_from`)."""
        if "vae_state_dict" not in state:
            raise KeyError("this checkpoint dict has no vae_state_dict (fix: read the file with "
                           "mbc_rl.checkpoint.load_checkpoint, which resolves vae_from)")
        vae = cls(**state["vae_config"]).to(device)
        vae.load_state_dict(state["vae_state_dict"])
        return vae


class HeightmapVAETrainer:
    """Adam on the rollout's height maps each iteration; a ring buffer of held-out maps; tau = their max error and
    edge_tau = their max tallest edge (when the maps' `grid` is known)."""

    def __init__(
        self,
        vae: HeightmapVAE,
        num_envs: int,
        device: str | torch.device,
        learning_rate: float = 1e-4,
        kl_weight: float = 1e-4,
        mini_batch_size: int = 4096,
        num_learning_epochs: int = 1,
        max_grad_norm: float = 1.0,
        holdout_fraction: float = 0.1,
        holdout_samples_per_iteration: int = 1024,
        holdout_capacity: int = 50000,
        tau_paper: float = 0.08,
        seed: int = 0,
        multi_gpu_cfg: dict | None = None,
        grid: tuple[int, int] | None = None,
    ) -> None:
        if num_envs < 2:
            raise ValueError("the VAE needs at least 2 envs: one to train on and one held out")
        self.vae = vae
        self.device = torch.device(device)
        self.kl_weight = kl_weight
        self.mini_batch_size = mini_batch_size
        self.num_learning_epochs = num_learning_epochs
        self.max_grad_norm = max_grad_norm
        self.holdout_samples_per_iteration = holdout_samples_per_iteration
        self.tau_paper = tau_paper
        self.world_size = multi_gpu_cfg["world_size"] if multi_gpu_cfg is not None else 1
        self.optimizer = make_optimizer("adam", vae.parameters(), learning_rate)
        # A seeded random env subset (not a stride) so held-out envs cover every terrain column however the env
        # assigns envs to columns
        num_holdout = min(max(1, round(holdout_fraction * num_envs)), num_envs - 1)
        perm = torch.randperm(num_envs, generator=torch.Generator().manual_seed(seed))
        self.holdout_mask = torch.zeros(num_envs, dtype=torch.bool)
        self.holdout_mask[perm[:num_holdout]] = True
        self.holdout_mask = self.holdout_mask.to(self.device)
        self.buffer = torch.zeros(holdout_capacity, vae.config["input_dim"], device=self.device)
        self.buffer_count = 0
        self.buffer_next = 0
        self.grid = tuple(grid) if grid is not None else None
        self.tau: float | None = None
        self.edge_tau: float | None = None
        self.tau_stats: dict[str, float] = {}

    def update(self, heightmaps: torch.Tensor) -> dict[str, float]:
        """Train on the rollout's maps [T, N, P] of the training envs; keep a sample of the held-out envs' maps."""
        train = heightmaps[:, ~self.holdout_mask].reshape(-1, heightmaps.shape[-1])
        held = heightmaps[:, self.holdout_mask].reshape(-1, heightmaps.shape[-1])
        remembered = self._remember(held)
        self.vae.train()
        recon_sum = torch.zeros((), device=self.device)
        kl_sum = torch.zeros((), device=self.device)
        steps = 0
        for _ in range(self.num_learning_epochs):
            for idx in torch.randperm(train.shape[0], device=self.device).split(self.mini_batch_size):
                loss, recon, kl = self.vae.loss(train[idx], self.kl_weight)
                self.optimizer.zero_grad()
                loss.backward()
                average_gradients(self.vae.parameters(), self.world_size)
                nn.utils.clip_grad_norm_(self.vae.parameters(), self.max_grad_norm)
                self.optimizer.step()
                recon_sum += recon.detach()
                kl_sum += kl.detach()
                steps += 1
        with torch.no_grad():
            holdout_error = self.vae.reconstruction_error(remembered).mean()
        return {"vae_recon": (recon_sum / steps).item(), "vae_kl": (kl_sum / steps).item(),
                "vae_holdout_error": holdout_error.item()}

    def _remember(self, maps: torch.Tensor) -> torch.Tensor:
        """Write a random sample of `maps` into the ring buffer (most recent maps win); return the sample."""
        k = min(self.holdout_samples_per_iteration, maps.shape[0], self.buffer.shape[0])
        rows = maps[torch.randperm(maps.shape[0], device=self.device)[:k]]
        slots = (self.buffer_next + torch.arange(k, device=self.device)) % self.buffer.shape[0]
        self.buffer[slots] = rows
        self.buffer_next = (self.buffer_next + k) % self.buffer.shape[0]
        self.buffer_count = min(self.buffer_count + k, self.buffer.shape[0])
        return rows

    @torch.no_grad()
    def compute_tau(self) -> float | None:
        """tau = max reconstruction error over the held-out buffer, of every rank (None until a map was seen); with a
        grid, edge_tau = max tallest edge over the same maps."""
        self.vae.eval()
        maps = self.buffer[: self.buffer_count]
        errors = torch.cat([self.vae.reconstruction_error(chunk) for chunk in maps.split(self.mini_batch_size)]) \
            if self.buffer_count else torch.zeros(0, device=self.device)
        edges = tallest_edge(maps, self.grid) if self.grid is not None else None
        if self.world_size > 1:  # all ranks' held-out maps: the same tau and statistics everywhere
            errors = all_gather_cat(errors)
            edges = all_gather_cat(edges) if edges is not None else None
        if errors.numel() == 0:
            return self.tau
        self.tau = errors.max().item()
        self.tau_stats = {"tau": self.tau, "holdout_mean": errors.mean().item(),
                          "holdout_p99": torch.quantile(errors, 0.99).item(), "holdout_maps": float(errors.numel())}
        if edges is not None:
            self.edge_tau = edges.max().item()
            self.tau_stats.update(edge_tau=self.edge_tau, edge_p99=torch.quantile(edges, 0.99).item())
        return self.tau

    def state_dict(self) -> dict:
        return {
            "vae_config": dict(self.vae.config),
            "vae_state_dict": self.vae.state_dict(),
            "vae_optimizer_state_dict": self.optimizer.state_dict(),
            "vae_tau": self.tau,
            "vae_tau_paper": self.tau_paper,
            "vae_tau_stats": dict(self.tau_stats),
            "vae_edge_tau": self.edge_tau,
            "vae_map_grid": self.grid,
            "vae_holdout_mask": self.holdout_mask.cpu(),
        }

    def load_state_dict(self, state: dict, load_optimizer: bool = True) -> None:
        self.vae.load_state_dict(state["vae_state_dict"])
        if load_optimizer:
            self.optimizer.load_state_dict(state["vae_optimizer_state_dict"])
        self.tau = state["vae_tau"]
        self.edge_tau = state.get("vae_edge_tau")  # None in checkpoints from before the edge test
        self.tau_stats = dict(state.get("vae_tau_stats", {}))
        mask = state["vae_holdout_mask"]
        if mask.shape == self.holdout_mask.shape:  # same envs: keep the held-out set disjoint from training
            self.holdout_mask = mask.to(self.device)
        else:
            print(f"[vae] checkpoint held out {mask.numel()} envs' maps, this run has {self.holdout_mask.numel()}: "
                  "using a new held-out subset")

