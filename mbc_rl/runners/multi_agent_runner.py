"""Stage 2 ("All Tasks train"): the stage-1 blind agent plus a new perceptive agent, trained together MAPPO-style.

Two agents, each with its own actor, critic, rollout storage, advantages, Adam and fixed learning rate (CTDE):
- blind: `RoaPPO` (stage 1's algorithm, the stage-2 table's Blind column), `self.alg`; its weights come from a
  stage-1 checkpoint (or from scratch, an ablation); ROA losses and the every-20-iterations history-encoder cadence
  as in stage 1;
- perceptive: `PerceptivePPO` (the shared PPO + the gated action penalty), `self.percep_alg`, a `PerceptiveActor`.

Per step t (docs/DESIGN.md, "Stage 2: MAPPO and the perception gate"; the groups: mbc_rl/agent_obs.py):
    a_blind  ~ pi_blind(o_t, v_hat, z, a_percep = mean a_percep_{t-1})      sampled first
    a_percep ~ pi_percep(o_t, h_t, a_blind_now = mean a_blind_t)            I_t = [E(h_t) <= tau] stored with it
    env.step(a_blind + a_percep); both agents store the env's reward
The loop is PolicyRunner's (through RoaRunner); this runner overrides the steps that differ (act, update, logs,
checkpoint keys). The frozen stage-1 VAE and tau live in the checkpoint. Under torchrun both agents average their gradients over the ranks.
"""

from __future__ import annotations

import math
import os

import torch
from tensordict import TensorDict

from configs.terrain import TERRAIN_TYPES
from mbc_rl.agent_obs import perceptive_obs, summed_action
from mbc_rl.algorithms.perception_gate import GateStatistics, PerceptionGate
from mbc_rl.algorithms.perceptive_ppo import PerceptivePPO
from mbc_rl.algorithms.roa_ppo import RoaPPO
from mbc_rl.checkpoint import CHECKPOINT_FORMAT, MULTI_AGENT_FORMAT, load_checkpoint
from mbc_rl.obs_layout import PERCEP_ACTION
from mbc_rl.runners.roa_runner import RoaRunner
from mbc_rl.runners.stage1_handoff import adopt_architecture, needs_stage1
from rsl_rl.env import VecEnv
from rsl_rl.utils import resolve_callable


def restart_action_std(actor: torch.nn.Module, init_std: float) -> None:
    """Set a loaded actor's action std back to init_std (rsl-rl's scalar or log parameter), so a run that goes on
    from a trained file explores as its own config says (the file's std is otherwise kept: it is a weight)."""
    dist = actor.distribution
    with torch.no_grad():
        if hasattr(dist, "std_param"):
            dist.std_param.fill_(init_std)
        else:
            dist.log_std_param.fill_(math.log(init_std))


def tile_type_table(env: VecEnv) -> torch.Tensor | None:
    """The terrain grid's tile types [rows, cols] (indices into TERRAIN_TYPES) on the curriculum's device, or None
    for an env without a terrain grid and curriculum."""
    terrain, curriculum = getattr(env, "terrain", None), getattr(env, "curriculum", None)
    if terrain is None or curriculum is None or getattr(terrain, "tile_type_ids", None) is None:
        return None
    return torch.as_tensor(terrain.tile_type_ids, dtype=torch.long, device=curriculum.cols.device)


class MultiAgentRunner(RoaRunner):
    """RoaRunner's blind agent (`alg`) plus the perceptive agent (`percep_alg`), the frozen VAE and the gate.

    Build with `stage1_checkpoint` for a new run, or without it and then `load()` a stage-2 checkpoint (resume; pass
    `adopt_architecture(train_cfg, state)` as train_cfg). `train_cfg` is `configs.train.Stage2Cfg.to_rsl_rl_dict()`.
    """

    alg: RoaPPO  # the blind agent, as in stage 1
    percep_alg: PerceptivePPO
    FORMAT = MULTI_AGENT_FORMAT

    def __init__(self, env: VecEnv, train_cfg: dict, log_dir: str | None = None, device: str = "cpu",
                 stage1_checkpoint: str | os.PathLike | None = None) -> None:
        stage1 = load_checkpoint(stage1_checkpoint, map_location=device) if stage1_checkpoint is not None else None
        if stage1 is not None:
            if stage1.get("format") != CHECKPOINT_FORMAT:
                raise ValueError(f"{stage1_checkpoint} is not a stage-1 checkpoint (format {stage1.get('format')!r})")
            train_cfg = adopt_architecture(train_cfg, stage1)
        super().__init__(env, train_cfg, log_dir, device)
        self.vae.freeze()  # a fixed familiarity test in stage 2, never trained
        # Without the VAE gate, the VAE only reports errors, and only once a stage-1 one is loaded
        mode = self.cfg["gate"]["mode"]
        self.gate = PerceptionGate(self.vae if mode == "vae" else None, tau=None, mode=mode,
                                   grid=getattr(self.env, "heightmap_grid", None))
        self.gate_stats = GateStatistics(len(TERRAIN_TYPES), self.device)
        self.tile_types = tile_type_table(self.env)  # for the per-terrain gate logs

        obs = self.env.get_observations().to(self.device)
        groups = self.cfg["percep"]["obs_groups"]
        # The perceptive storage keeps only what its actor and critic read (no proprio history: half the memory)
        self.percep_keys = [k for k in dict.fromkeys(groups["actor"] + groups["critic"]) if k in obs.keys()]
        zeros = torch.zeros(self.env.num_envs, device=self.device)
        percep_obs = perceptive_obs(obs, self.percep_keys, torch.zeros_like(obs[PERCEP_ACTION]), zeros)
        percep_cfg = {**self.cfg["percep"], "num_steps_per_env": self.cfg["num_steps_per_env"],
                      "multi_gpu": self.cfg["multi_gpu"]}
        alg_class = resolve_callable(percep_cfg["algorithm"]["class_name"])
        self.percep_alg = alg_class.construct_algorithm(percep_obs, self.env, percep_cfg, self.device)
        if not isinstance(self.percep_alg, PerceptivePPO):
            raise TypeError(f"percep.algorithm must be a PerceptivePPO, got {type(self.percep_alg).__name__}")
        self.percep_alg.graphed = self.graphed_update()
        self.cfg["percep"]["obs_groups"] = percep_cfg["obs_groups"]
        self.obs_shapes.update({key: tuple(value.shape[1:]) for key, value in percep_obs.items()})  # both agents
        self.initialized_from: str | None = None
        self.stage1_info: dict = {}
        if stage1 is not None:
            self.load_stage1(stage1, str(stage1_checkpoint))
        elif not needs_stage1(self.cfg):
            self.initialized_from = "scratch"
        if self.cfg["percep_critic_init"] == "blind":
            self._copy_blind_critic()

    @property
    def agents(self) -> tuple:
        return (self.alg, self.percep_alg)

    # --- initialisation -------------------------------------------------------------------------------------------
    def load_stage1(self, state: dict, source: str = "") -> None:
        """Blind actor + critic (if pretrained), the VAE and tau from a stage-1 checkpoint; fresh optimizers."""
        if self.cfg["blind_init"] == "pretrained":
            self.alg.load(state, {"actor": True, "critic": True}, strict=True)
        self.vae.load_state_dict(state["vae_state_dict"])
        self.gate.vae = self.vae.freeze()
        self.vae_trainer.tau, self.vae_trainer.tau_stats = state["vae_tau"], dict(state.get("vae_tau_stats", {}))
        configured = self.cfg["gate"]["tau"]
        if configured is None and state["vae_tau"] is None:
            raise ValueError(f"{source} has no measured tau (stage 1 never saw held-out maps); set gate.tau")
        self.gate.tau = float(configured if configured is not None else state["vae_tau"])
        self.gate.set_edge_tau(self.edge_tau(state.get("vae_edge_tau"), source, new_run=True))
        self.stage1_info = {"checkpoint": source, "iteration": state["iter"], "tau_measured": state["vae_tau"],
                            "tau_paper": state.get("vae_tau_paper"), "tau_source": "config" if configured is not None
                            else "stage1", "edge_tau_measured": state.get("vae_edge_tau")}
        self.initialized_from = source or "stage1"

    def edge_tau(self, measured: float | None, source: str, new_run: bool) -> float | None:
        """The edge test's threshold: gate.edge_tau, else the file's (stage 1's measurement, or the one a stage-2 run
        trained with); None when the test is off. A new run from a stage-1 file without one stops with the fix; a
        stage-2 file from before the test goes on with E alone, as it trained."""
        gate = self.cfg["gate"]
        if gate["mode"] != "vae" or not gate.get("edge_test", False):
            return None
        if gate.get("edge_tau") is not None:
            return float(gate["edge_tau"])
        if measured is None and new_run:
            raise ValueError(f"{source} has no measured edge_tau (a stage-1 run from before the edge test): set "
                             "gate.edge_tau (python scripts/gate_check.py --checkpoint <it> measures it on stage-1 "
                             "maps) or gate.edge_test=false (the paper's E-only test)")
        if measured is None:
            print(f"[gate] {source} has no edge_tau (a run from before the edge test): the gate reads E alone; set "
                  "gate.edge_tau to add the edge test")
        return measured

    def _copy_blind_critic(self) -> None:
        blind_groups, percep_groups = self.cfg["obs_groups"]["critic"], self.cfg["percep"]["obs_groups"]["critic"]
        if blind_groups != percep_groups or self.cfg["critic"] != self.cfg["percep"]["critic"]:
            raise ValueError("percep_critic_from_blind needs the two critics to match: blind "
                             f"{blind_groups} {self.cfg['critic']} vs perceptive {percep_groups} "
                             f"{self.cfg['percep']['critic']}")
        self.percep_alg.critic.load_state_dict(self.alg.critic.state_dict())

    # --- the loop's stage-2 steps ---------------------------------------------------------------------------------
    def _start_learning(self, init_at_random_ep_len: bool) -> TensorDict:
        if self.initialized_from is None:
            raise RuntimeError("the stage-2 runner has no initial weights: pass stage1_checkpoint= (a new run) or "
                               "load() a stage-2 checkpoint (resume)")
        if not self.gate.ready:
            raise RuntimeError("the perception gate has no tau: load a stage-1 checkpoint or set gate.tau")
        return super()._start_learning(init_at_random_ep_len)

    def begin_iteration(self, it: int) -> None:
        super().begin_iteration(it)
        self.gate_stats.reset()

    def act(self, obs: TensorDict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Both agents in the stage-2 order; the summed action, and each agent's for the next step's groups."""
        a_blind = self.alg.act(obs)
        blind_mean = self.alg.actor.output_mean
        gate, errors = self.gate(obs[self.heightmap_key])
        a_percep = self.percep_alg.act(perceptive_obs(obs, self.percep_keys, blind_mean, gate))
        percep_mean = self.percep_alg.actor.output_mean
        self.gate_stats.add(gate, errors, percep_mean, self.env_tile_types())
        return summed_action(a_blind, a_percep), {"a_blind": a_blind, "a_percep": percep_mean}

    def env_tile_types(self) -> torch.Tensor | None:
        """Each env's current tile type [N] (None without a terrain grid)."""
        if self.tile_types is None:
            return None
        return self.tile_types[self.env.curriculum.levels, self.env.curriculum.cols]

    def update(self) -> dict[str, float]:
        loss_dict = {f"blind/{k}": v for k, v in self.alg.update().items()}
        loss_dict.update({f"percep/{k}": v for k, v in self.percep_alg.update().items()})
        return loss_dict

    def rollout_scalars(self) -> dict[str, float]:
        """Each agent's rollout: its stored (time-out bootstrapped) reward, return, value, action size and std."""
        out = {}
        for name, alg in (("blind", self.alg), ("percep", self.percep_alg)):
            st = alg.storage
            out.update({f"Agent/{name}/mean_step_reward": st.rewards.mean().item(),
                        f"Agent/{name}/mean_return": st.returns.mean().item(),
                        f"Agent/{name}/mean_value": st.values.mean().item(),
                        f"Agent/{name}/action_rms": st.actions.pow(2).mean().sqrt().item(),
                        f"Agent/{name}/mean_action_std": alg.get_policy().output_std.mean().item()})
        return out

    def iteration_scalars(self) -> dict[str, float]:
        gate = self.gate_stats.summary(TERRAIN_TYPES if self.tile_types is not None else None)
        if self.gate.vae is None:  # no VAE loaded: no reconstruction errors to report
            gate = {k: v for k, v in gate.items() if not k.startswith("recon_error")}
        out = {f"Gate/{k}": v for k, v in gate.items()}
        if self.gate.tau is not None:
            out["Gate/tau"] = self.gate.tau
        if self.gate.edge_tau is not None:
            out["Gate/edge_tau"] = self.gate.edge_tau
        out.update({"LearningRate/blind": self.alg.learning_rate, "LearningRate/percep": self.percep_alg.learning_rate})
        return {**out, **super().iteration_scalars()}

    # --- checkpoints ----------------------------------------------------------------------------------------------
    def measure_tau(self) -> None:
        """Nothing: tau is fixed in stage 2."""

    def checkpoint_state(self) -> dict:
        return {"blind": self.alg.save(), "percep": self.percep_alg.save(),
                "vae_config": dict(self.vae.config), "vae_state_dict": self.vae.state_dict(),
                "vae_tau": self.vae_trainer.tau, "vae_tau_paper": self.vae_trainer.tau_paper,
                "vae_tau_stats": dict(self.vae_trainer.tau_stats),
                "tau": self.gate.tau, "edge_tau": self.gate.edge_tau, "vae_map_grid": self.gate.grid,
                "gate_mode": self.gate.mode, "stage1": dict(self.stage1_info)}

    def format_error(self, source: str, fmt) -> str:
        return (f"{source} is not a stage-2 checkpoint (format {fmt!r}); a stage-1 checkpoint starts stage 2 through "
                "stage1_checkpoint / --stage1-checkpoint")

    def restore_state(self, loaded: dict, source: str, load_cfg: dict | None, strict: bool) -> bool:
        """Both agents (models, optimizers), the frozen VAE, tau and the stage-1 source."""
        load_iteration = self.alg.load(loaded["blind"], load_cfg, strict)
        self.percep_alg.load(loaded["percep"], load_cfg, strict)
        if load_cfg is not None and self.cfg["percep"].get("restart_std"):  # a warm start, not a resume
            restart_action_std(self.percep_alg.actor, self.cfg["percep"]["actor"]["distribution_cfg"]["init_std"])
        self.vae.load_state_dict(loaded["vae_state_dict"])
        self.vae.freeze()
        self.vae_trainer.tau, self.vae_trainer.tau_stats = loaded["vae_tau"], dict(loaded["vae_tau_stats"])
        self.gate.tau = loaded["tau"]
        self.gate.set_edge_tau(self.edge_tau(loaded.get("edge_tau"), source, new_run=False))
        self.stage1_info = dict(loaded["stage1"])
        if self.stage1_info:  # the run started from a stage-1 VAE: it reports errors in every gate mode
            self.gate.vae = self.vae
        self.initialized_from = str(source)
        return load_iteration
