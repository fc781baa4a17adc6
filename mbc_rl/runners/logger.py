"""The runners' logger: rsl-rl's (all TensorBoard scalars) with one console line per iteration and a device ring of
finished episodes instead of per-step host reads."""

from __future__ import annotations

import contextlib
import io
import statistics

import torch

from rsl_rl.utils.logger import Logger


class RoaLogger(Logger):
    """rsl-rl's logger (all TensorBoard scalars) with one console line per iteration instead of its block.

    Finished episodes' returns and lengths go to a device ring of the last 100 (rsl-rl's deques hold as many),
    read once per iteration in `log()`: rsl-rl's per-step `nonzero()` and `.cpu()` made every env step wait.
    """

    RING = 100

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._episode_ring = torch.zeros(2, self.RING + 1, device=self.device)  # [return, length]; slot RING: spare
        self._episodes_done = torch.zeros((), dtype=torch.long, device=self.device)

    def process_env_step(self, rewards: torch.Tensor, dones: torch.Tensor, extras: dict,
                         intrinsic_rewards: torch.Tensor | None = None) -> None:
        if self.writer is None or intrinsic_rewards is not None:  # RND's split buffers: rsl-rl's path
            super().process_env_step(rewards, dones, extras, intrinsic_rewards)
            return
        if "episode" in extras:
            self.ep_extras.append(extras["episode"])
        elif "log" in extras:
            self.ep_extras.append(extras["log"])
        self.cur_reward_sum += rewards
        self.cur_episode_length += 1
        done = dones > 0
        # finished episodes take consecutive ring slots; the others all write the spare slot
        order = torch.cumsum(done.long(), dim=0) - 1
        slot = torch.where(done, (self._episodes_done + order) % self.RING, self.RING)
        self._episode_ring[0].scatter_(0, slot, self.cur_reward_sum)
        self._episode_ring[1].scatter_(0, slot, self.cur_episode_length)
        self._episodes_done += done.sum()
        self.cur_reward_sum.masked_fill_(done, 0.0)
        self.cur_episode_length.masked_fill_(done, 0.0)

    def _sync_episode_buffers(self) -> None:
        """The ring's episodes into rsl-rl's deques: one host read per iteration."""
        count = min(int(self._episodes_done), self.RING)
        if count == 0 or self.cfg["algorithm"].get("rnd_cfg"):
            return
        ring = self._episode_ring[:, :count].cpu()
        self.rewbuffer.clear()
        self.lenbuffer.clear()
        self.rewbuffer.extend(ring[0].tolist())
        self.lenbuffer.extend(ring[1].tolist())

    def log(self, it: int, start_it: int, total_it: int, collect_time: float, learn_time: float, loss_dict: dict,
            learning_rate: float, action_std: torch.Tensor, rnd_weight: float | None, **kwargs) -> None:
        self._sync_episode_buffers()
        with contextlib.redirect_stdout(io.StringIO()):
            super().log(it, start_it, total_it, collect_time, learn_time, loss_dict, learning_rate, action_std,
                        rnd_weight, **kwargs)
        if self.writer is None:
            return
        steps = self.cfg["num_steps_per_env"] * self.num_envs * self.gpu_world_size
        reward = f"{statistics.mean(self.rewbuffer):.2f}" if self.rewbuffer else "n/a"
        length = f"{statistics.mean(self.lenbuffer):.1f}" if self.lenbuffer else "n/a"
        losses = " ".join(f"{k} {v:.4g}" for k, v in loss_dict.items())
        print(f"[it {it + 1}/{total_it}] {steps / (collect_time + learn_time):.0f} steps/s | reward {reward} | "
              f"ep len {length} | lr {learning_rate:.2e} | {losses}", flush=True)
