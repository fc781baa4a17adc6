"""Stage 1 ("Blind Pretrain"): rsl-rl's OnPolicyRunner training the ROA blind agent and the height-map VAE together.

Each iteration: the rollout (acting on z_priv, or on z_hist every `history_encoder_interval` iterations), the VAE
update on that rollout's height maps, the ROA-PPO update, TensorBoard logging and a one-line console summary. Every
save measures tau on the held-out maps and writes the checkpoint atomically (mbc_rl/checkpoint.py).
Under torchrun every rank runs this loop on its own envs with the networks kept identical (mbc_rl/distributed.py);
rank 0 alone logs and writes checkpoints.
"""

from __future__ import annotations

import contextlib
import io
import os
import statistics
import time

import torch
from tensordict import TensorDict

from mbc_rl.algorithms.graphed_update import GraphedUpdate
from mbc_rl.algorithms.roa_ppo import RoaPPO
from mbc_rl.checkpoint import CHECKPOINT_FORMAT, atomic_save, load_checkpoint
from mbc_rl.distributed import broadcast_module, init_process_group
from mbc_rl.modules.heightmap_vae import HeightmapVAE, HeightmapVAETrainer
from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils import check_nan
from rsl_rl.utils.logger import Logger

PERCEP_ACTION_KEY = "a_percep"
BLIND_ACTION_KEY = "a_blind"


class AgentActionObs(VecEnv):
    """Adds the agents' action groups to the env's observations.

    `a_percep` is zeros (stage 1); a stage-2 driver overwrites the key in the TensorDict before `alg.act(obs)`.
    `a_blind` is the blind agent's previous action (zero after a reset): the critic's a_blind input. The previous
    action, not the current mean, because a value function must depend on the state only, and the previous
    action is part of it (action delay, smoothness rewards); in stage 2 it also tells the critic each agent's share.
    """

    def __init__(self, env: VecEnv) -> None:
        self.env = env
        self.num_envs = env.num_envs
        self.num_actions = env.num_actions
        self.device = env.device
        self.cfg = env.cfg
        self.a_percep = torch.zeros(env.num_envs, env.num_actions, device=env.device)
        self.a_blind = torch.zeros(env.num_envs, env.num_actions, device=env.device)

    @property
    def max_episode_length(self):
        return self.env.max_episode_length

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length_buf = value

    def __getattr__(self, name: str):
        # Everything else (terrain, curriculum, perception switch, ...) is the wrapped env's
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def get_observations(self) -> TensorDict:
        return self._with_actions(self.env.get_observations())

    def step(self, actions: torch.Tensor, a_blind: torch.Tensor | None = None):
        """Apply `actions`; record `a_blind` (default: `actions`, the stage-1 case) as the blind agent's action."""
        obs, rewards, dones, extras = self.env.step(actions)
        blind = actions if a_blind is None else a_blind
        self.a_blind = torch.where(dones.view(-1, 1).bool(), torch.zeros_like(blind), blind.to(self.device))
        return self._with_actions(obs), rewards, dones, extras

    def _with_actions(self, obs: TensorDict) -> TensorDict:
        obs = obs.copy()  # shallow: never add keys to a TensorDict the env may keep
        obs[PERCEP_ACTION_KEY] = self.a_percep
        obs[BLIND_ACTION_KEY] = self.a_blind
        return obs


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


class RoaRunner(OnPolicyRunner):
    """OnPolicyRunner for ROA-PPO + the height-map VAE; `current_learning_iteration` counts completed iterations."""

    alg: RoaPPO

    def __init__(self, env: VecEnv, train_cfg: dict, log_dir: str | None = None, device: str = "cpu") -> None:
        env = env if isinstance(env, AgentActionObs) else AgentActionObs(env)
        if train_cfg.get("tf32_matmul", False):  # process-wide, as torch offers it; a no-op on CPU
            torch.backends.cuda.matmul.allow_tf32 = True
        super().__init__(env, train_cfg, log_dir, device)
        if not isinstance(self.alg, RoaPPO):
            raise TypeError(f"RoaRunner needs algorithm.class_name to be a RoaPPO, got {type(self.alg).__name__}")
        self.logger = RoaLogger(log_dir=log_dir, cfg=self.cfg, env_cfg=self.env.cfg, num_envs=self.env.num_envs,
                                is_distributed=self.is_distributed, gpu_world_size=self.gpu_world_size,
                                gpu_global_rank=self.gpu_global_rank, device=self.device)
        obs = self.env.get_observations()
        self.obs_shapes = {key: tuple(value.shape[1:]) for key, value in obs.items()}
        vae_cfg = self.cfg["vae"]
        self.heightmap_key = vae_cfg["heightmap_key"]
        self.vae = HeightmapVAE(obs[self.heightmap_key].shape[-1], **vae_cfg["model"]).to(self.device)
        self.vae_trainer = HeightmapVAETrainer(self.vae, self.env.num_envs, self.device, **vae_cfg["trainer"],
                                               multi_gpu_cfg=self.cfg["multi_gpu"])
        self._saved_at: int | None = None
        self.alg.graphed = self.graphed_update()

    def graphed_update(self) -> GraphedUpdate | None:
        """A CUDA-graph holder for one agent's minibatch steps when runner.cuda_graph_update is on and the run is on
        one CUDA device (else None: eager). Multi-GPU runs stay eager: the gradient all-reduce sits between backward
        and step, outside any capture."""
        if not self.cfg.get("cuda_graph_update", False) or self.is_distributed:
            return None
        if torch.device(self.device).type != "cuda":
            return None
        return GraphedUpdate(self.device)

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's torchrun setup, with gloo allowed for `--device cpu` (tests); NCCL on cuda:<local rank>."""
        self.cfg["multi_gpu"] = init_process_group(self.device)
        self.is_distributed = self.cfg["multi_gpu"] is not None
        ranks = self.cfg["multi_gpu"] or {"global_rank": 0, "local_rank": 0, "world_size": 1}
        self.gpu_global_rank, self.gpu_local_rank = ranks["global_rank"], ranks["local_rank"]
        self.gpu_world_size = ranks["world_size"]

    def broadcast_parameters(self) -> None:
        """Rank 0's networks on every rank before training (rsl-rl's sync): the blind agent and the VAE."""
        self.alg.broadcast_parameters()
        broadcast_module(self.vae)

    def _start_learning(self, init_at_random_ep_len: bool) -> TensorDict:
        """What every learn() does first: random episode phases, train mode, rank-0 weights, the log writer."""
        if init_at_random_ep_len:
            self.env.episode_length_buf = torch.randint_like(
                self.env.episode_length_buf, high=int(self.env.max_episode_length)
            )
        self.train_mode()
        if self.is_distributed:
            self.broadcast_parameters()
        self.logger.init_logging_writer()
        return self.env.get_observations().to(self.device)

    def train_mode(self) -> None:
        self.alg.train_mode()

    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        obs = self._start_learning(init_at_random_ep_len)
        start_it = self.current_learning_iteration
        total_it = start_it + num_learning_iterations
        for it in range(start_it, total_it):
            start = time.time()
            self.alg.begin_iteration(it)
            with torch.inference_mode():
                for _ in range(self.cfg["num_steps_per_env"]):
                    actions = self.alg.act(obs)
                    obs, rewards, dones, extras = self.env.step(actions.to(self.env.device))
                    if self.cfg.get("check_for_nan", True):
                        check_nan(obs, rewards, dones)
                    obs, rewards, dones = obs.to(self.device), rewards.to(self.device), dones.to(self.device)
                    self.alg.process_env_step(obs, rewards, dones, extras)
                    self.logger.process_env_step(rewards, dones, extras)
                collect_time = time.time() - start
                start = time.time()
                self.alg.compute_returns(obs)
            # The VAE reads the rollout's maps before the PPO update recycles the storage
            loss_dict = self.vae_trainer.update(self.alg.storage.observations[self.heightmap_key])
            loss_dict.update(self.alg.update())
            learn_time = time.time() - start
            self.current_learning_iteration = it + 1
            self.logger.log(it=it, start_it=start_it, total_it=total_it, collect_time=collect_time,
                            learn_time=learn_time, loss_dict=loss_dict, learning_rate=self.alg.learning_rate,
                            action_std=self.alg.get_policy().output_std, rnd_weight=None)
            self._log_scalars(it, {"ROA/reg_coef": self.alg.roa_reg_coef,
                                   "ROA/history_iteration": float(self.alg.history_iteration)})
            if self.current_learning_iteration % self.cfg["save_interval"] == 0:
                self.save_checkpoint()
        if self._saved_at != self.current_learning_iteration:
            self.save_checkpoint()

    def save_checkpoint(self) -> str | None:
        """Measure tau on the held-out maps, log it, save model_<completed iterations>.pt (needs a log_dir and rank 0).
        Every rank calls it at the same iterations: tau is a collective over the ranks' held-out maps."""
        self.vae_trainer.compute_tau()
        self._saved_at = self.current_learning_iteration  # on every rank, so none measures tau again at the end
        stats = self.vae_trainer.tau_stats
        if stats:
            self._log_scalars(self.current_learning_iteration - 1, {
                "VAE/tau": stats["tau"], "VAE/tau_paper": self.vae_trainer.tau_paper,
                "VAE/holdout_error_mean": stats["holdout_mean"], "VAE/holdout_error_p99": stats["holdout_p99"],
            })
        if self.logger.writer is None:
            return None
        path = os.path.join(self.logger.log_dir, f"model_{self.current_learning_iteration}.pt")
        self.save(path)
        return path

    def _log_scalars(self, it: int, scalars: dict[str, float]) -> None:
        if self.logger.writer is not None:
            for key, value in scalars.items():
                self.logger.writer.add_scalar(key, value, it)

    def save(self, path: str, infos: dict | None = None) -> None:
        saved = self.alg.save()
        saved.update(self.vae_trainer.state_dict())
        saved.update(format=CHECKPOINT_FORMAT, iter=self.current_learning_iteration, infos=infos, train_cfg=self.cfg,
                     obs_shapes=self.obs_shapes, num_actions=self.env.num_actions, **self.curriculum_state())
        atomic_save(saved, path)
        self.logger.save_model(path, self.current_learning_iteration)

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True,
             map_location: str | None = None) -> dict | None:
        """Restore models, optimizers (PPO, history encoder, estimator, VAE), tau and the iteration count.

        `load_cfg` is rsl-rl's (actor, critic, optimizer, iteration) plus `vae`; None loads everything.
        """
        return self.load_state(load_checkpoint(path, map_location=map_location or self.device), str(path), load_cfg,
                               strict)

    def load_state(self, loaded: dict, source: str, load_cfg: dict | None = None,
                   strict: bool = True) -> dict | None:
        """`load` from a checkpoint dict already read (train.py reads --init-weights once, to check its stage)."""
        if loaded.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{source} is not a {CHECKPOINT_FORMAT} checkpoint (format {loaded.get('format')!r})")
        if self.alg.load(loaded, load_cfg, strict):
            self.current_learning_iteration = loaded["iter"]
        if load_cfg is None or load_cfg.get("vae"):
            self.vae_trainer.load_state_dict(loaded, load_optimizer=load_cfg is None or bool(load_cfg.get("optimizer")))
        if load_cfg is None:  # a resume, not a warm start from weights
            self.restore_curriculum(loaded)
        return loaded["infos"]

    # --- terrain curriculum across resumes -------------------------------------------------------------------------
    def curriculum_state(self) -> dict:
        """The robots' terrain levels, saved so a resumed run starts where its robots were (legged_gym redraws
        them, and the robots climb back one level per episode)."""
        curriculum = getattr(self.env, "curriculum", None)
        return {} if curriculum is None else {"curriculum_levels": curriculum.levels.detach().cpu()}

    def restore_curriculum(self, loaded: dict) -> None:
        """Each env's saved level (its tile from its next episode on) when the run has as many envs as the saved one."""
        curriculum, levels = getattr(self.env, "curriculum", None), loaded.get("curriculum_levels")
        if curriculum is None or levels is None or not getattr(curriculum, "enabled", False):
            return
        if levels.numel() != curriculum.levels.numel():
            print(f"[resume] {levels.numel()} saved terrain levels for {curriculum.levels.numel()} envs: the "
                  "levels start afresh", flush=True)
            return
        levels = levels.to(curriculum.levels.device, curriculum.levels.dtype)
        curriculum.levels = levels.clamp(0, curriculum.num_rows - 1)

    def get_inference_policy(self, device: str | None = None):
        """The deploy path (history encoder + estimator) as a callable on observation TensorDicts."""
        self.alg.eval_mode()
        return self.alg.get_policy().to(device).deploy_forward
