"""One PPO agent on the env, and the loop every runner shares: rsl-rl's OnPolicyRunner with the steps split out so
that a subclass overrides only what differs (stage 1, RoaRunner: the ROA agent and the height-map VAE; stage 2,
MultiAgentRunner: two agents and the perception gate). Alone, it trains the comparison methods' single policies
(mbc_rl/methods.py: Baseline, RMA, MLith, Dual-History).

Each iteration: `begin_iteration` (the algorithm's per-iteration schedule), `collect_rollout` (the agents act, the env
steps, the storages fill, returns), `update`, TensorBoard scalars and a one-line console summary. Every save writes
the checkpoint atomically (mbc_rl/checkpoint.py). Under torchrun every rank runs this loop on its own envs with the
networks kept identical (mbc_rl/distributed.py); rank 0 alone logs and writes checkpoints.
"""

from __future__ import annotations

import os
import time

import torch
from tensordict import TensorDict

from mbc_rl.agent_obs import AgentActionObs
from mbc_rl.algorithms.graphed_update import GraphedUpdate
from mbc_rl.algorithms.ppo_base import BasePPO
from mbc_rl.checkpoint import POLICY_FORMAT, atomic_save, load_checkpoint
from mbc_rl.distributed import init_process_group
from mbc_rl.runners.logger import RoaLogger
from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils import check_nan


class PolicyRunner(OnPolicyRunner):
    """OnPolicyRunner for one BasePPO agent; `current_learning_iteration` counts completed iterations.

    `init_checkpoint`: a new run starts its actor and critic from this file's (RMA's phase 2 from phase 1).
    """

    ALGORITHM: type = BasePPO  # what algorithm.class_name must resolve to
    FORMAT = POLICY_FORMAT  # what save writes and load_state accepts

    def __init__(self, env: VecEnv, train_cfg: dict, log_dir: str | None = None, device: str = "cpu",
                 init_checkpoint: str | os.PathLike | None = None) -> None:
        env = env if isinstance(env, AgentActionObs) else AgentActionObs(env)
        if train_cfg.get("tf32_matmul", False):  # process-wide, as torch offers it; a no-op on CPU
            torch.backends.cuda.matmul.allow_tf32 = True
        super().__init__(env, train_cfg, log_dir, device)
        if not isinstance(self.alg, self.ALGORITHM):
            raise TypeError(f"{type(self).__name__} needs algorithm.class_name to be a {self.ALGORITHM.__name__}, "
                            f"got {type(self.alg).__name__}")
        self.logger = RoaLogger(log_dir=log_dir, cfg=self.cfg, env_cfg=self.env.cfg, num_envs=self.env.num_envs,
                                is_distributed=self.is_distributed, gpu_world_size=self.gpu_world_size,
                                gpu_global_rank=self.gpu_global_rank, device=self.device)
        self.obs_shapes = {key: tuple(value.shape[1:]) for key, value in self.env.get_observations().items()}
        self._saved_at: int | None = None
        self.alg.graphed = self.graphed_update()
        self.initialized_from = None if init_checkpoint is None else str(init_checkpoint)
        if init_checkpoint is not None:
            self.load_weights(load_checkpoint(init_checkpoint, map_location=self.device), str(init_checkpoint))

    def graphed_update(self) -> GraphedUpdate | None:
        """A CUDA-graph holder for one agent's minibatch steps when runner.cuda_graph_update is on and the run is on
        one CUDA device (else None: eager). Multi-GPU runs stay eager: the gradient all-reduce sits between backward
        and step, outside any capture; a recurrent actor too: its minibatches vary in shape."""
        if not self.cfg.get("cuda_graph_update", False) or self.is_distributed:
            return None
        if torch.device(self.device).type != "cuda" or self.alg.actor.is_recurrent:
            return None
        return GraphedUpdate(self.device)

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's torchrun setup, with gloo allowed for `--device cpu` (tests); NCCL on cuda:<local rank>."""
        self.cfg["multi_gpu"] = init_process_group(self.device)
        self.is_distributed = self.cfg["multi_gpu"] is not None
        ranks = self.cfg["multi_gpu"] or {"global_rank": 0, "local_rank": 0, "world_size": 1}
        self.gpu_global_rank, self.gpu_local_rank = ranks["global_rank"], ranks["local_rank"]
        self.gpu_world_size = ranks["world_size"]

    @property
    def agents(self) -> tuple:
        """The learning agents, each with its own storage and update (here: one)."""
        return (self.alg,)

    def broadcast_parameters(self) -> None:
        """Rank 0's networks on every rank before training."""
        for alg in self.agents:
            alg.broadcast_parameters()

    def train_mode(self) -> None:
        for alg in self.agents:
            alg.train_mode()

    # --- the loop every runner shares -------------------------------------------------------------------------------
    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        obs = self._start_learning(init_at_random_ep_len)
        start_it = self.current_learning_iteration
        total_it = start_it + num_learning_iterations
        for it in range(start_it, total_it):
            start = time.time()
            self.begin_iteration(it)
            obs = self.collect_rollout(obs)
            collect_time = time.time() - start
            start = time.time()
            scalars = self.rollout_scalars()  # before the update clears the storages
            loss_dict = self.update()
            learn_time = time.time() - start
            self.current_learning_iteration = it + 1
            self.logger.log(it=it, start_it=start_it, total_it=total_it, collect_time=collect_time,
                            learn_time=learn_time, loss_dict=loss_dict, learning_rate=self.alg.learning_rate,
                            action_std=self.alg.get_policy().output_std, rnd_weight=None)
            self._log_scalars(it, {**scalars, **self.iteration_scalars()})
            if self.current_learning_iteration % self.cfg["save_interval"] == 0:
                self.save_checkpoint()
        if self._saved_at != self.current_learning_iteration:
            self.save_checkpoint()

    def _start_learning(self, init_at_random_ep_len: bool) -> TensorDict:
        """Random episode phases, train mode, rank-0 weights, the log writer; the first observation."""
        if init_at_random_ep_len:
            self.env.episode_length_buf = torch.randint_like(
                self.env.episode_length_buf, high=int(self.env.max_episode_length)
            )
        self.train_mode()
        if self.is_distributed:
            self.broadcast_parameters()
        self.logger.init_logging_writer()
        return self.env.get_observations().to(self.device)

    def begin_iteration(self, it: int) -> None:
        self.alg.begin_iteration(it)  # e.g. ROA-PPO's rollout latent (z_priv / z_hist) and coefficient

    def act(self, obs: TensorDict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The action the env applies, and the agents' actions the env wrapper records (one agent: the applied one)."""
        return self.alg.act(obs), {}

    def collect_rollout(self, obs: TensorDict) -> TensorDict:
        """num_steps_per_env steps into every agent's storage, then their returns; returns the last observation."""
        with torch.inference_mode():
            for _ in range(self.cfg["num_steps_per_env"]):
                actions, agent_actions = self.act(obs)
                obs, rewards, dones, extras = self.env.step(actions.to(self.env.device), **agent_actions)
                if self.cfg.get("check_for_nan", True):
                    check_nan(obs, rewards, dones)
                obs, rewards, dones = obs.to(self.device), rewards.to(self.device), dones.to(self.device)
                for alg in self.agents:  # cooperative: one reward for all agents
                    alg.process_env_step(obs, rewards, dones, extras)
                self.logger.process_env_step(rewards, dones, extras)
            for alg in self.agents:
                alg.compute_returns(obs)
        return obs

    def update(self) -> dict[str, float]:
        return self.alg.update()

    def rollout_scalars(self) -> dict[str, float]:
        """Scalars read from the filled storages (one agent: none)."""
        return {}

    def iteration_scalars(self) -> dict[str, float]:
        return self.alg.iteration_scalars()

    def _log_scalars(self, it: int, scalars: dict[str, float]) -> None:
        if self.logger.writer is not None:
            for key, value in scalars.items():
                self.logger.writer.add_scalar(key, value, it)

    # --- checkpoints ------------------------------------------------------------------------------------------------
    def save_checkpoint(self) -> str | None:
        """model_<completed iterations>.pt in the log dir (needs a writer: rank 0). Every rank calls it at the same
        iterations (`prepare_checkpoint` may be a collective)."""
        self.prepare_checkpoint()
        self._saved_at = self.current_learning_iteration  # on every rank, so none saves again at the end
        if self.logger.writer is None:
            return None
        path = os.path.join(self.logger.log_dir, f"model_{self.current_learning_iteration}.pt")
        self.save(path)
        return path

    def prepare_checkpoint(self) -> None:
        """What a save measures first (stage 1: tau); here nothing."""

    def checkpoint_state(self) -> dict:
        """The runner's own checkpoint keys: rsl-rl PPO's (and its subclass's optimizer states)."""
        return self.alg.save()

    def save(self, path: str, infos: dict | None = None) -> None:
        saved = {**self.checkpoint_state(), "format": self.FORMAT, "iter": self.current_learning_iteration,
                 "infos": infos, "train_cfg": self.cfg, "obs_shapes": self.obs_shapes,
                 "num_actions": self.env.num_actions, **self.curriculum_state()}
        atomic_save(saved, path)
        self.logger.save_model(path, self.current_learning_iteration)

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True,
             map_location: str | None = None) -> dict | None:
        """Restore models, optimizers and the iteration count. `load_cfg` is rsl-rl's (actor, critic, optimizer,
        iteration, and a subclass's keys); None loads everything (a resume)."""
        return self.load_state(load_checkpoint(path, map_location=map_location or self.device), str(path), load_cfg,
                               strict)

    def load_state(self, loaded: dict, source: str, load_cfg: dict | None = None,
                   strict: bool = True) -> dict | None:
        """`load` from a checkpoint dict already read (train.py reads it once, to check its stage or architecture)."""
        if loaded.get("format") != self.FORMAT:
            raise ValueError(self.format_error(source, loaded.get("format")))
        if self.restore_state(loaded, source, load_cfg, strict):
            self.current_learning_iteration = loaded["iter"]
        if load_cfg is None:  # a resume, not a warm start from weights
            self.restore_curriculum(loaded)
        return loaded["infos"]

    def load_weights(self, loaded: dict, source: str) -> None:
        """A new run's actor and critic from another run of the same method (fresh optimizers, iteration 0)."""
        self.load_state(loaded, source, load_cfg={"actor": True, "critic": True})

    def format_error(self, source: str, fmt) -> str:
        return f"{source} is not a {self.FORMAT} checkpoint (format {fmt!r})"

    def restore_state(self, loaded: dict, source: str, load_cfg: dict | None, strict: bool) -> bool:
        """The agent from `checkpoint_state`'s keys; True where the saved iteration count applies."""
        method, saved = self.cfg.get("method"), loaded["train_cfg"].get("method")
        if method != saved:
            raise ValueError(f"{source} was trained by method {saved!r}, not {method!r} (fix: --method {saved})")
        return self.alg.load(loaded, load_cfg, strict)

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

    # --- deploy: one home, mbc_rl/controller.py (export: mbc_rl/export.py) ----------------------------------------
    def get_inference_policy(self, device: str | None = None):
        raise RuntimeError("deploy from a checkpoint: mbc_rl.controller.load_controller(path); "
                                  "export: python -m mbc_rl.export --checkpoint PATH --out DIR")

    export_policy_to_jit = export_policy_to_onnx = get_inference_policy
