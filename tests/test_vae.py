"""Height-map VAE: the error definition, learning on synthetic terrain, held-out envs, tau = the held-out maximum."""

from __future__ import annotations

import pytest
import torch

from mbc_rl.modules.heightmap_vae import HeightmapVAE, HeightmapVAETrainer
from tests.fake_env import synthetic_heightmaps

P = 247


def rollout_maps(generator: torch.Generator, steps: int = 4, num_envs: int = 64) -> torch.Tensor:
    return synthetic_heightmaps(steps * num_envs, generator).view(steps, num_envs, P)


def test_reconstruction_error_is_the_papers_mean_squared_error_on_the_mean_latent():
    torch.manual_seed(0)
    vae = HeightmapVAE(P)
    h = torch.randn(5, P) * 0.1
    mu, _ = vae.encode(h)
    expected = ((vae.decode(mu) - h) ** 2).sum(dim=1) / P
    error = vae.reconstruction_error(h)
    assert error.shape == (5,)
    torch.testing.assert_close(error, expected)
    vae.train()  # deterministic in either mode: no sampling on this path
    torch.testing.assert_close(vae.reconstruction_error(h), error)


def test_architecture_matches_the_papers_table():
    vae = HeightmapVAE(P)
    linears = [m for m in vae.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(P, 512), (512, 72), (36, 512), (512, P)]


def test_loss_terms_by_hand():
    vae = HeightmapVAE(4, latent_dim=2, hidden_dims=[8])
    h = torch.zeros(3, 4)
    with torch.no_grad():
        for p in vae.parameters():
            p.zero_()  # mu = 0, log_var = 0: KL = 0 and the decoder outputs 0
    total, recon, kl = vae.loss(h + 1.0, kl_weight=0.5)
    assert recon.item() == pytest.approx(1.0)  # (0 - 1)^2 everywhere
    assert kl.item() == pytest.approx(0.0)
    assert total.item() == pytest.approx(1.0)


def test_error_falls_with_training_and_tau_is_the_held_out_maximum():
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    vae = HeightmapVAE(P)
    trainer = HeightmapVAETrainer(vae, num_envs=64, device="cpu", learning_rate=1e-3, mini_batch_size=64,
                                  holdout_fraction=0.25, holdout_samples_per_iteration=32, holdout_capacity=256)
    probe = synthetic_heightmaps(512, torch.Generator().manual_seed(99))
    with torch.no_grad():
        before = vae.reconstruction_error(probe).mean().item()
    for _ in range(40):
        stats = trainer.update(rollout_maps(generator))
    with torch.no_grad():
        after = vae.reconstruction_error(probe).mean().item()
    assert after < 0.3 * before
    assert set(stats) == {"vae_recon", "vae_kl", "vae_holdout_error"}

    tau = trainer.compute_tau()
    with torch.no_grad():
        errors = vae.reconstruction_error(trainer.buffer[: trainer.buffer_count])
    assert trainer.buffer_count == 256
    assert tau == pytest.approx(errors.max().item())
    assert trainer.tau_stats["holdout_mean"] <= tau
    assert trainer.tau_stats["holdout_maps"] == 256


def test_held_out_envs_are_never_trained_on_and_fill_the_buffer():
    torch.manual_seed(0)
    num_envs, steps = 20, 3
    vae = HeightmapVAE(P)
    trainer = HeightmapVAETrainer(vae, num_envs=num_envs, device="cpu", holdout_fraction=0.2,
                                  holdout_samples_per_iteration=1000, holdout_capacity=1000)
    held = trainer.holdout_mask.nonzero().flatten().tolist()
    assert len(held) == 4
    # Each env's map is constant and equal to its id: the buffer's rows say whose maps they are
    maps = torch.arange(num_envs, dtype=torch.float).view(1, num_envs, 1).expand(steps, num_envs, P).contiguous()
    seen: list[torch.Tensor] = []
    original_loss = vae.loss

    def recording_loss(h, kl_weight):
        seen.append(h[:, 0].clone())
        return original_loss(h, kl_weight)

    vae.loss = recording_loss
    trainer.update(maps)
    trained_ids = set(torch.cat(seen).long().tolist())
    assert trained_ids == set(range(num_envs)) - set(held)
    assert trainer.buffer_count == steps * len(held)
    assert set(trainer.buffer[: trainer.buffer_count, 0].long().tolist()) == set(held)


def test_ring_buffer_keeps_the_most_recent_maps():
    vae = HeightmapVAE(P)
    trainer = HeightmapVAETrainer(vae, num_envs=2, device="cpu", holdout_fraction=0.5,
                                  holdout_samples_per_iteration=3, holdout_capacity=5)
    for value in range(4):
        trainer._remember(torch.full((3, P), float(value)))
    assert trainer.buffer_count == 5
    assert sorted(trainer.buffer[:, 0].tolist()) == [2.0, 2.0, 3.0, 3.0, 3.0]


def test_state_round_trip_restores_weights_optimizer_tau_and_held_out_envs():
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    trainer = HeightmapVAETrainer(HeightmapVAE(P), num_envs=16, device="cpu", seed=3)
    trainer.update(rollout_maps(generator, num_envs=16))
    trainer.compute_tau()
    state = trainer.state_dict()

    other = HeightmapVAETrainer(HeightmapVAE(P), num_envs=16, device="cpu", seed=4)
    assert not torch.equal(other.holdout_mask, trainer.holdout_mask)
    other.load_state_dict(state)
    assert other.tau == trainer.tau and other.tau is not None
    assert torch.equal(other.holdout_mask, trainer.holdout_mask)
    for a, b in zip(other.vae.parameters(), trainer.vae.parameters()):
        assert torch.equal(a, b)
    assert other.optimizer.state_dict()["state"][0]["step"] == trainer.optimizer.state_dict()["state"][0]["step"]
    rebuilt = HeightmapVAE.from_state(state).freeze()
    probe = rollout_maps(generator, num_envs=16)[0]
    torch.testing.assert_close(rebuilt.reconstruction_error(probe), trainer.vae.reconstruction_error(probe))
    assert not any(p.requires_grad for p in rebuilt.parameters()) and not rebuilt.training


def test_needs_an_env_to_hold_out():
    with pytest.raises(ValueError):
        HeightmapVAETrainer(HeightmapVAE(P), num_envs=1, device="cpu")
