"""RoaLogger's device-side episode ring gives the statistics rsl-rl's own logger computes, without host reads."""

import statistics

import torch

from mbc_rl.runners.logger import RoaLogger
from rsl_rl.utils.logger import Logger


class _Writer:
    def add_scalar(self, *args, **kwargs):
        pass


def _loggers(num_envs):
    cfg = {"algorithm": {}, "num_steps_per_env": 4, "logger": "tensorboard"}
    out = []
    for cls in (Logger, RoaLogger):
        lg = cls(log_dir=None, cfg=cfg, env_cfg={}, num_envs=num_envs, is_distributed=False, gpu_world_size=1,
                 gpu_global_rank=0, device="cpu")
        lg.writer = _Writer()
        out.append(lg)
    return out


def test_ring_matches_rsl_rl_deques_over_many_episodes():
    g = torch.Generator().manual_seed(0)
    reference, ours = _loggers(7)
    for _ in range(300):
        rewards = torch.randn(7, generator=g)
        dones = torch.rand(7, generator=g) < 0.3
        reference.process_env_step(rewards, dones, {"log": {"/x": torch.ones(())}})
        ours.process_env_step(rewards, dones, {"log": {"/x": torch.ones(())}})
    ours._sync_episode_buffers()
    assert len(ours.rewbuffer) == len(reference.rewbuffer) == 100
    # the ring keeps exactly the deque's last 100 episodes (slots follow rsl-rl's env order within a step)
    torch.testing.assert_close(torch.tensor(sorted(ours.rewbuffer)), torch.tensor(sorted(reference.rewbuffer)))
    assert sorted(ours.lenbuffer) == sorted(reference.lenbuffer)
    assert abs(statistics.mean(ours.rewbuffer) - statistics.mean(reference.rewbuffer)) < 1e-5
    torch.testing.assert_close(ours.cur_reward_sum, reference.cur_reward_sum)
    assert len(ours.ep_extras) == len(reference.ep_extras) == 300


def test_few_episodes_and_none():
    reference, ours = _loggers(3)
    ours._sync_episode_buffers()
    assert len(ours.rewbuffer) == 0
    for step in range(5):
        dones = torch.tensor([step == 2, False, step == 4])
        for lg in (reference, ours):
            lg.process_env_step(torch.tensor([1.0, 2.0, 3.0]), dones, {})
    ours._sync_episode_buffers()
    assert sorted(ours.rewbuffer) == sorted(reference.rewbuffer) == [3.0, 15.0]
    assert sorted(ours.lenbuffer) == sorted(reference.lenbuffer) == [3.0, 5.0]
