"""Training settings of the blind agent, stage 1 and stage 2: every paper value once, with its table.

Tables cited are the MBC paper's appendix: "PPO Parameters in Blind Policy Training" (stage-1 table),
"PPO Parameters in Advanced Perceptual Policy Training" (stage-2 table, Blind Policy column) and
"Network Architecture" (Blind Policy column). Values marked (ours) are not in the paper; docs/DESIGN.md says why.
`BlindAgentCfg.to_rsl_rl_dict()` is the dict rsl-rl's OnPolicyRunner (and our RoaRunner) takes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from mbc_rl.obs_layout import BLIND_ACTOR_OBS, CRITIC_OBS, HEIGHTMAP, PERCEP_ACTOR_OBS


@dataclass
class PolicyCfg:
    """The ROA actor (mbc_rl/modules/roa_actor.py)."""

    class_name: str = "mbc_rl.modules.roa_actor:RoaActor"
    hidden_dims: list[int] = field(default_factory=lambda: [512, 256, 128])  # "Network Architecture": Actor
    activation: str = "elu"  # (ours) legged_gym / extreme-parkour
    init_std: float = 1.0  # (ours) rsl-rl's default initial action std
    obs_normalization: bool = False  # (ours) the env already scales every observation (DESIGN.md)
    priv_encoder_dims: list[int] = field(default_factory=lambda: [256, 128])  # "Network Architecture": Priv Encoder
    latent_dim: int = 16  # (ours) z from 20 env parameters
    estimator_dims: list[int] = field(default_factory=lambda: [256, 128])  # (ours) v_hat MLP
    history_frame_embed_dim: int = 32  # (ours) history encoder: per-frame Linear ...
    history_conv_channels: list[int] = field(default_factory=lambda: [32, 16])  # (ours) ... then 1-D convs over
    history_conv_kernels: list[int] = field(default_factory=lambda: [4, 2])  # (ours) ... time, sized for 10
    history_conv_strides: list[int] = field(default_factory=lambda: [2, 1])  # (ours) ... frames (extreme-parkour)


@dataclass
class CriticCfg:
    """Asymmetric critic on the global state [o_t, v_t, e_t, h_t, a_percep, a_blind] (rsl-rl MLPModel)."""

    class_name: str = "MLPModel"
    hidden_dims: list[int] = field(default_factory=lambda: [512, 256, 128])  # "Network Architecture": Critic
    activation: str = "elu"  # (ours)
    obs_normalization: bool = False  # (ours)


@dataclass
class PpoCfg:
    """rsl-rl PPO's settings; both stages' tables give every agent the same values (stage-1 table, and both columns
    of the stage-2 table), except the learning rate and its schedule."""

    gamma: float = 0.99  # Discount factor
    lam: float = 0.95  # GAE discount factor
    num_learning_epochs: int = 5  # Epochs per Rollout
    num_mini_batches: int = 4  # Minibatches per Epoch
    entropy_coef: float = 0.01  # Entropy Bonus
    value_loss_coef: float = 1.0  # Value Loss Coefficient
    clip_param: float = 0.2  # Clip range
    schedule: str = "adaptive"  # stage-1 table: "KL Adaptive Learning Rate"
    desired_kl: float = 0.01  # stage-1 table: Desired KL Divergence (stage 2: only the adaptive-rate ablation)
    learning_rate: float = 1e-3  # (ours) start of the adaptive rate, rsl-rl's default
    max_grad_norm: float = 1.0  # (ours) rsl-rl's default
    use_clipped_value_loss: bool = True  # (ours) rsl-rl's default


PAPER_BLIND_ACTION_PENALTY = 0.1  # stage-1 table: Action Penalty Coefficient (off by default, see BlindPpoCfg)


@dataclass
class BlindPpoCfg(PpoCfg):
    # the stage-1 table's Action Penalty Coefficient is PAPER_BLIND_ACTION_PENALTY; ours is 0: fine-tuned from the
    # same weights on the box terrain it climbs 100 % of up stairs against 92 % with 0.1 (DESIGN.md, "ROA-PPO")
    action_penalty_coef: float = 0.0
    # (ours) on mean_i mean_j mu_ij^2: with "sum" (the P form) the first GPU run's mean actions shrank to 0.024 rad
    # offsets and the robots stood still (DESIGN.md, "ROA-PPO")
    action_penalty_reduction: str = "mean"


@dataclass
class RoaCfg:
    history_encoder_interval: int = 20  # stage-1 table: Using history encoder frequency
    reg_coef_start: float = 0.0  # (ours) ROA regularizer ramp, extreme-parkour's [0 -> 0.1, from 2000 over 3000]
    reg_coef_end: float = 0.1  # (ours)
    reg_ramp_start: int = 2000  # (ours) iteration
    reg_ramp_iterations: int = 3000  # (ours)
    history_encoder_learning_rate: float = 1e-3  # (ours) its own Adam
    estimator_learning_rate: float = 1e-4  # (ours) its own Adam, as extreme-parkour


@dataclass
class VaeCfg:
    heightmap_key: str = HEIGHTMAP
    hidden_dims: list[int] = field(default_factory=lambda: [512])  # "Network Architecture": VAE Hidden Dims
    latent_dim: int = 36  # "Network Architecture": VAE Latent Dims
    activation: str = "elu"  # (ours)
    learning_rate: float = 1e-4  # stage-1 table: Height Map VAE Learning rate
    kl_weight: float = 1e-4  # (ours) on KL per map vs the per-point MSE: keeps reconstructions sharp
    mini_batch_size: int = 4096  # (ours)
    num_learning_epochs: int = 1  # (ours) one pass over each rollout's maps
    holdout_fraction: float = 0.1  # (ours) envs whose maps are never trained on: tau's held-out set
    holdout_samples_per_iteration: int = 1024  # (ours) held-out maps kept per iteration ...
    holdout_capacity: int = 50000  # (ours) ... in a ring buffer of the most recent ones
    tau_paper: float = 0.08  # stage-2 table: Reconstruction threshold (logged beside the measured tau)
    seed: int = 0  # (ours) picks the held-out envs


@dataclass
class RunnerCfg:
    num_steps_per_env: int = 21  # stage-1 table: Timesteps per rollout
    num_envs: int = 4096  # stage-1 table: Environments
    max_iterations: int = 10000  # (ours) the paper gives no iteration count
    save_interval: int = 100  # (ours)
    experiment_name: str = "go2_mbc"
    logger: str = "tensorboard"
    check_for_nan: bool = False  # (ours) 8 host syncs per step; the env already resets non-finite worlds
    tf32_matmul: bool = True  # (ours) TF32 tensor cores for fp32 matmuls on CUDA: the update is 0.59 of a stage-2
    #                           iteration (DESIGN.md, "Benchmarks"); PPO tolerates TF32's ~1e-3 relative error
    cuda_graph_update: bool = True  # (ours) replay each minibatch step as a CUDA graph (mbc_rl/algorithms/
    #                                 graphed_update.py) on a single CUDA device: the update is host-bound (1.7x on
    #                                 the H100, DESIGN.md "Benchmarks"); CPU and multi-GPU runs update eagerly
    actor_obs: list[str] = field(default_factory=lambda: list(BLIND_ACTOR_OBS))  # s_blind = [o_t, v_hat, e_t, a_percep]
    critic_obs: list[str] = field(default_factory=lambda: list(CRITIC_OBS))  # s_critic = [o_t, v_t, e_t, h_t, a_p, a_b]


@dataclass
class BlindAgentCfg:
    """Everything one stage needs to train the blind agent."""

    stage: int = 1
    seed: int = 1  # (ours)
    policy: PolicyCfg = field(default_factory=PolicyCfg)
    critic: CriticCfg = field(default_factory=CriticCfg)
    ppo: BlindPpoCfg = field(default_factory=BlindPpoCfg)
    roa: RoaCfg = field(default_factory=RoaCfg)
    vae: VaeCfg = field(default_factory=VaeCfg)
    runner: RunnerCfg = field(default_factory=RunnerCfg)

    def to_rsl_rl_dict(self, run_name: str = "") -> dict:
        p, c, ppo, roa, vae, r = self.policy, self.critic, self.ppo, self.roa, self.vae, self.runner
        return {
            "seed": self.seed,
            "stage": self.stage,
            "run_name": run_name,
            "experiment_name": r.experiment_name,
            "num_steps_per_env": r.num_steps_per_env,
            "save_interval": r.save_interval,
            "logger": r.logger,
            "check_for_nan": r.check_for_nan,
            "tf32_matmul": r.tf32_matmul,
            "cuda_graph_update": r.cuda_graph_update,
            "obs_groups": {"actor": list(r.actor_obs), "critic": list(r.critic_obs)},
            "algorithm": {
                "class_name": "mbc_rl.algorithms.roa_ppo:RoaPPO",
                **dataclasses.asdict(ppo),
                "history_encoder_interval": roa.history_encoder_interval,
                "roa_reg_coef_start": roa.reg_coef_start,
                "roa_reg_coef_end": roa.reg_coef_end,
                "roa_reg_ramp_start": roa.reg_ramp_start,
                "roa_reg_ramp_iterations": roa.reg_ramp_iterations,
                "history_encoder_learning_rate": roa.history_encoder_learning_rate,
                "estimator_learning_rate": roa.estimator_learning_rate,
            },
            "actor": {
                "class_name": p.class_name,
                "hidden_dims": list(p.hidden_dims),
                "activation": p.activation,
                "obs_normalization": p.obs_normalization,
                "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": p.init_std},
                "latent_dim": p.latent_dim,
                "priv_encoder_dims": list(p.priv_encoder_dims),
                "estimator_dims": list(p.estimator_dims),
                "history_encoder_cfg": {
                    "frame_embed_dim": p.history_frame_embed_dim,
                    "conv_channels": list(p.history_conv_channels),
                    "conv_kernels": list(p.history_conv_kernels),
                    "conv_strides": list(p.history_conv_strides),
                },
            },
            "critic": dataclasses.asdict(c),
            "vae": {
                "heightmap_key": vae.heightmap_key,
                "model": {"latent_dim": vae.latent_dim, "hidden_dims": list(vae.hidden_dims),
                          "activation": vae.activation},
                "trainer": {
                    "learning_rate": vae.learning_rate,
                    "kl_weight": vae.kl_weight,
                    "mini_batch_size": vae.mini_batch_size,
                    "num_learning_epochs": vae.num_learning_epochs,
                    "max_grad_norm": ppo.max_grad_norm,
                    "holdout_fraction": vae.holdout_fraction,
                    "holdout_samples_per_iteration": vae.holdout_samples_per_iteration,
                    "holdout_capacity": vae.holdout_capacity,
                    "tau_paper": vae.tau_paper,
                    "seed": vae.seed,
                },
            },
        }


def stage1_blind() -> BlindAgentCfg:
    """Stage 1, "Blind Pretrain": the stage-1 table, less its action penalty (BlindPpoCfg)."""
    return BlindAgentCfg(stage=1)


def stage2_blind() -> BlindAgentCfg:
    """The blind agent's column of the stage-2 table; the VAE is frozen there (its settings are unused)."""
    cfg = BlindAgentCfg(stage=2)
    cfg.ppo.learning_rate = 1e-5  # stage-2 table: Learning rate (Blind Policy), a fixed rate ...
    cfg.ppo.schedule = "fixed"  # ... so no KL adaptation
    cfg.ppo.action_penalty_coef = 0.0  # stage-2 table: Action Penalty Coefficient "None" (Blind Policy)
    cfg.roa.history_encoder_interval = 20  # stage-2 table: Using history encoder frequency (Blind Policy)
    cfg.roa.reg_coef_start = cfg.roa.reg_coef_end  # (ours) the stage-1 ramp is over: hold its end value
    cfg.roa.reg_ramp_iterations = 0
    return cfg


# --- stage 2, "All Tasks train": the blind agent above plus the perceptive agent and the perception gate -------------
# Tables: "PPO Parameters in Advanced Perceptual Policy Training" (stage-2 table, Perceptive Policy column unless
# marked Blind), "Network Architecture" (Perceptive Policy column), the "Comparison" methods list and "Ablation
# Studies". mbc_rl/runners/multi_agent_runner.py reads `Stage2Cfg.to_rsl_rl_dict()`.


@dataclass
class PerceptivePolicyCfg:
    """The perceptive actor (mbc_rl/modules/perceptive_actor.py) on s_percep = [o_t, h_t, a_blind]."""

    class_name: str = "mbc_rl.modules.perceptive_actor:PerceptiveActor"
    hidden_dims: list[int] = field(default_factory=lambda: [512, 256, 128])  # "Network Architecture": Actor (Percep.)
    activation: str = "elu"  # (ours)
    init_std: float = 0.25  # (ours) its noise lands on top of a pretrained gait: 0.5 made 4 in 5 stage-2 episodes
    #                         end in a fall, against 1 in 5 in stage 1 (DESIGN.md, "Perceptive exploration noise")
    max_std: float = 0.25  # (ours) noise cap = init_std: with the entropy bonus alone it grew 0.25 -> 0.54 in 530
    #                        iterations and the reward fell with it (DESIGN.md, "Perceptive exploration noise")
    obs_normalization: bool = False  # (ours) the env already scales every observation
    zero_init_output: bool = True  # (ours) a_percep = 0 at the start: the sum begins as the pretrained blind agent
    restart_std: bool = False  # (ours) --init-weights: the loaded actor explores at init_std, not at the file's std
    #                            (a raised max_std alone let it drift 0.25 -> 0.29 in 320 iterations; DESIGN.md,
    #                            "Perceptive exploration noise")


@dataclass
class PerceptivePpoCfg(PpoCfg):
    learning_rate: float = 1e-4  # stage-2 table: Learning rate (Perceptive Policy), fixed ...
    schedule: str = "fixed"  # ... ("Ablation Studies": adaptive rates were unstable here)


@dataclass
class GateCfg:
    """The perception-cooperation constraint: lambda_a x mean_i I_i sum_j mu_ij^2, I_i = [E_i <= tau]."""

    action_penalty_coef: float = 0.01  # stage-2 table: Action Penalty Coefficient (Perceptive Policy), lambda_a
    regularizer: bool = True  # False: lambda_a = 0, "Ours w/o Regularizer" ("Comparison" methods) = "Without VAE
    #                           and cooperation regularization" ("Ablation Studies")
    use_vae: bool = True  # False: no familiarity test, I_i = 1 for every sample (plain action penalty; DESIGN.md)
    tau: float | None = None  # None: tau measured in stage 1 (the Method's max held-out error); a number overrides,
    #                           e.g. 0.08 = stage-2 table: Reconstruction threshold
    edge_test: bool = True  # (ours) familiar also needs the tallest map edge <= edge_tau: E alone reads pits and
    #                         highlands familiar (docs/experiments/2026-12-18_gate_study.md); False: the paper's test
    edge_tau: float | None = None  # None: measured in stage 1 (max tallest edge of the held-out maps); a number, m


@dataclass
class Stage2Cfg:
    """Everything stage 2 needs. `runner` is shared with `blind.runner` (one set of rollout/save settings)."""

    stage: int = 2
    seed: int = 1  # (ours)
    blind: BlindAgentCfg = field(default_factory=stage2_blind)
    percep_policy: PerceptivePolicyCfg = field(default_factory=PerceptivePolicyCfg)
    percep_critic: CriticCfg = field(default_factory=CriticCfg)  # "Network Architecture": Critic (Perceptive Policy)
    percep_ppo: PerceptivePpoCfg = field(default_factory=PerceptivePpoCfg)
    gate: GateCfg = field(default_factory=GateCfg)
    runner: RunnerCfg = field(default_factory=lambda: RunnerCfg(experiment_name="go2_mbc_stage2"))
    stage1_experiment_name: str = "go2_mbc"  # where train.py looks for the latest stage-1 run by default
    blind_pretrained: bool = True  # False: "Without pre-training the blind policy in the first stage" (Ablation)
    adaptive_lr: bool = False  # True: "Our method with KL adaptive learning rate" (Ablation), both agents
    percep_critic_from_blind: bool = True  # (ours) the perceptive critic starts as a copy of the blind critic

    def __post_init__(self) -> None:
        self.blind.runner = self.runner  # num_steps_per_env, num_envs, save_interval, obs lists: one source

    def to_rsl_rl_dict(self, run_name: str = "") -> dict:
        """The blind agent's rsl-rl dict at the top level (RoaPPO reads it as in stage 1) plus `percep`, `gate`."""
        out = self.blind.to_rsl_rl_dict(run_name=run_name)
        out.update(seed=self.seed, stage=self.stage)
        schedule = "adaptive" if self.adaptive_lr else "fixed"
        out["algorithm"]["schedule"] = schedule
        p, g = self.percep_policy, self.gate
        if not 0.0 < p.init_std <= p.max_std:
            raise ValueError(f"percep_policy.init_std ({p.init_std}) must be in (0, percep_policy.max_std = "
                             f"{p.max_std}] (fix: --train-set percep_policy.max_std={p.init_std}, or a smaller init_std)")
        out["percep"] = {
            "obs_groups": {"actor": list(PERCEP_ACTOR_OBS), "critic": list(self.runner.critic_obs)},
            "algorithm": {
                "class_name": "mbc_rl.algorithms.perceptive_ppo:PerceptivePPO",
                **dataclasses.asdict(self.percep_ppo),
                "schedule": schedule,
                "action_penalty_coef": g.action_penalty_coef if g.regularizer else 0.0,
            },
            "actor": {
                "class_name": p.class_name,
                "hidden_dims": list(p.hidden_dims),
                "activation": p.activation,
                "obs_normalization": p.obs_normalization,
                "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": p.init_std,
                                     "std_range": [0.0, p.max_std]},  # rsl-rl clamps the std into this range
                "zero_init_output": p.zero_init_output,
            },
            "critic": dataclasses.asdict(self.percep_critic),
            "restart_std": p.restart_std,
        }
        out["gate"] = {"mode": "vae" if g.use_vae else "always", "tau": g.tau, "regularizer": g.regularizer,
                       "edge_test": g.edge_test, "edge_tau": g.edge_tau,
                       "action_penalty_coef": out["percep"]["algorithm"]["action_penalty_coef"]}
        out["blind_init"] = "pretrained" if self.blind_pretrained else "scratch"
        out["percep_critic_init"] = "blind" if self.percep_critic_from_blind else "scratch"
        out["stage1_experiment_name"] = self.stage1_experiment_name
        return out


def stage2_mbc() -> Stage2Cfg:
    """Stage 2 as the paper trains it: pretrained blind agent, new perceptive agent, VAE gate, fixed rates."""
    return Stage2Cfg()


def train_cfg(stage: int = 1) -> BlindAgentCfg | Stage2Cfg:
    """The task registry's training-config factory (envs/registry.py): stage 1's blind agent, or all of stage 2
    (`Stage2Cfg.to_rsl_rl_dict()` keeps the blind agent's stage-2 dict at its top level)."""
    factories = {1: stage1_blind, 2: stage2_mbc}
    if stage not in factories:
        raise ValueError(f"stage must be 1 or 2, got {stage}")
    return factories[stage]()
