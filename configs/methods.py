"""The comparison methods' training settings (MBC paper, "Comparison" and "Ablation Studies"): every value once, with
its source. docs/DESIGN.md, "The comparison methods", says why each choice where the MBC paper is silent.

Sources: the MBC paper's tables (PPO, "Network Architecture") for everything the methods share, so that only the
method differs; Kumar et al. 2021 (RMA), Agarwal et al. 2023 (MLith) and Li et al. 2024 (Dual-History) for their
networks; (ours) where neither gives a value. Every method gets MBC's budget: stage 1 + stage 2 iterations
(`BUDGET`), on the stage-2 terrain mix with the height-map noise on (the env of MBC's stage 2), with MBC's critic on the
global state. The MBC ablations are Stage2Cfg switches (configs/train.py) and share MBC's stage-1 run.
`MethodCfg.to_rsl_rl_dict()` is the dict mbc_rl/runners/policy_runner.py takes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from configs.overrides import apply_overrides
from configs.train import CriticCfg, PolicyCfg, PpoCfg, RoaCfg, RunnerCfg, Stage2Cfg
from mbc_rl.obs_layout import BLIND_ACTOR_OBS, HEIGHTMAP, HISTORY, PROPRIO

BUDGET = 2 * RunnerCfg().max_iterations  # MBC's stage 1 + stage 2 iterations: every method trains this long


@dataclass
class HeightmapActorCfg:
    """Baseline: rsl-rl's MLP on [o_t, h_t] (mbc_rl/modules/heightmap_actor.py)."""

    class_name: str = "mbc_rl.modules.heightmap_actor:HeightmapActor"
    hidden_dims: list[int] = field(default_factory=lambda: [512, 256, 128])  # MBC "Network Architecture": Actor
    activation: str = "elu"  # (ours) as MBC's actors
    # (ours) from scratch, 1.0 (rsl-rl's default) made the noise's action-rate penalty outweigh the tracking, so the
    # clipped reward paid 0 and the std grew 1.0 -> 5.3 (docs/experiments/2026-12-23_rival_exploration_noise.md)
    init_std: float = 0.5
    max_std: float = 0.5  # (ours) noise cap = init_std, as the perceptive agent's; MBC's blind std ends at 0.23
    obs_normalization: bool = False  # (ours) the env already scales every observation


@dataclass
class GruActorCfg(HeightmapActorCfg):
    """MLith: a GRU over [o_t, h_t], then an MLP head (mbc_rl/modules/gru_actor.py)."""

    class_name: str = "mbc_rl.modules.gru_actor:GruActor"
    rnn_hidden_dim: int = 256  # (ours) rsl-rl's RNNModel default: the papers give no width
    rnn_num_layers: int = 1  # (ours) one GRU layer


@dataclass
class DualHistoryActorCfg(HeightmapActorCfg):
    """Dual-History: the newest frames into the MLP, a CNN over the long history (mbc_rl/modules/dual_history_actor.py)."""

    class_name: str = "mbc_rl.modules.dual_history_actor:DualHistoryActor"
    history_length: int = 100  # Li et al.: a 2 s long history; 100 frames at our 50 Hz (the env's obs.history_length)
    short_frames: int = 4  # Li et al.: the short history's 4 steps
    long_latent_dim: int = 32  # (ours)
    frame_embed_dim: int = 32  # (ours) ROA's history-encoder layout, sized for 100 frames:
    conv_channels: list[int] = field(default_factory=lambda: [32, 32, 32])  # (ours)
    conv_kernels: list[int] = field(default_factory=lambda: [8, 5, 5])  # (ours)
    conv_strides: list[int] = field(default_factory=lambda: [4, 2, 1])  # (ours) 100 -> 24 -> 10 -> 6 frames


@dataclass
class RmaPolicyCfg(PolicyCfg):
    """RMA: ROA's actor with the map in o_t (mbc_rl/modules/rma_actor.py); sizes from Kumar et al. 2021."""

    class_name: str = "mbc_rl.modules.rma_actor:RmaActor"
    init_std: float = HeightmapActorCfg.init_std  # (ours) as every rival's, from scratch: HeightmapActorCfg
    max_std: float = HeightmapActorCfg.max_std
    hidden_dims: list[int] = field(default_factory=lambda: [128, 128, 128])  # Kumar et al.: base policy 3 x 128
    priv_encoder_dims: list[int] = field(default_factory=lambda: [256, 128])  # Kumar et al.: env-factor encoder
    latent_dim: int = 8  # Kumar et al.: extrinsics z, 8 dimensions
    history_length: int = 50  # Kumar et al.: the adaptation module reads the last 50 steps (env obs.history_length)
    history_frame_embed_dim: int = 32  # Kumar et al.: each step embedded to 32, then
    history_conv_channels: list[int] = field(default_factory=lambda: [32, 32, 32])  # 3 1-D convolutions over time
    history_conv_kernels: list[int] = field(default_factory=lambda: [8, 5, 5])  # Kumar et al.
    history_conv_strides: list[int] = field(default_factory=lambda: [4, 1, 1])  # Kumar et al.: 50 -> 11 -> 7 -> 3


def actor_dict(actor) -> dict:
    """A single-policy actor config as rsl-rl's dict: its fields, with init_std and max_std as the Gaussian's; the
    history length goes to the env, not the actor; a CNN's layout nests as `long_encoder_cfg`."""
    out = dataclasses.asdict(actor)
    init_std, max_std = out.pop("init_std"), out.pop("max_std")
    if not 0.0 < init_std <= max_std:
        raise ValueError(f"actor.init_std ({init_std}) must be in (0, actor.max_std = {max_std}] "
                         f"(fix: --train-set actor.max_std={init_std}, or a smaller init_std)")
    out["distribution_cfg"] = {"class_name": "GaussianDistribution", "init_std": init_std,
                               "std_range": [0.0, max_std]}  # rsl-rl clamps the std into this range
    out.pop("history_length", None)
    conv = {k: out.pop(k) for k in ("frame_embed_dim", "conv_channels", "conv_kernels", "conv_strides") if k in out}
    if conv:
        out["long_encoder_cfg"] = conv
    return out


@dataclass
class MethodCfg:
    """One single-policy method's run (PolicyRunner): its actor, MBC's critic and PPO table, the env it trains on."""

    method: str
    actor: HeightmapActorCfg | PolicyCfg  # one of the actor configs above
    actor_obs: list[str]
    algorithm: str = "mbc_rl.algorithms.ppo_base:BasePPO"
    stage: int = 1
    seed: int = 1  # (ours) as MBC's
    critic: CriticCfg = field(default_factory=CriticCfg)  # MBC's critic on the global state
    ppo: PpoCfg = field(default_factory=PpoCfg)  # MBC's stage-1 table: KL-adaptive rate, 5 epochs, 4 minibatches
    runner: RunnerCfg = field(default_factory=lambda: RunnerCfg(max_iterations=BUDGET))
    env_stage: int = 2  # the stage-2 terrain mix and height-map noise (configs/go2_mbc.py)
    phase1_experiment_name: str | None = None  # a phase-2 run starts from this experiment's latest run

    def __post_init__(self) -> None:
        self.runner.experiment_name = f"go2_{self.method}" if self.stage == 1 else f"go2_{self.method}_stage2"
        self.runner.actor_obs = list(self.actor_obs)

    @property
    def env_overrides(self) -> dict:
        """What this method changes in the env: the history length its networks read."""
        length = getattr(self.actor, "history_length", None)
        return {} if length is None else {"obs.history_length": length}

    def to_rsl_rl_dict(self, run_name: str = "") -> dict:
        r = self.runner
        return {
            "method": self.method, "seed": self.seed, "stage": self.stage, "run_name": run_name,
            "experiment_name": r.experiment_name, "num_steps_per_env": r.num_steps_per_env,
            "save_interval": r.save_interval, "logger": r.logger, "check_for_nan": r.check_for_nan,
            "tf32_matmul": r.tf32_matmul, "cuda_graph_update": r.cuda_graph_update,
            "obs_groups": {"actor": list(r.actor_obs), "critic": list(r.critic_obs)},
            "algorithm": {"class_name": self.algorithm, **dataclasses.asdict(self.ppo)},
            "actor": actor_dict(self.actor),
            "critic": dataclasses.asdict(self.critic),
            "env_overrides": self.env_overrides,
            "phase1_experiment_name": self.phase1_experiment_name,
        }


@dataclass
class RmaCfg(MethodCfg):
    """RMA's two phases on RoaPPO: phase 1 PPO with z = priv_encoder(e_t), the adaptation module untouched; phase 2
    the policy frozen and every iteration a history-encoder one (rollouts on z_hat, only the adaptation module and
    the estimator learn), Kumar et al.'s supervised phase on the policy's own data."""

    roa: RoaCfg = field(default_factory=lambda: RoaCfg(reg_coef_start=0.0, reg_coef_end=0.0))  # RMA: no ROA term
    action_penalty_coef: float = 0.0  # RMA's loss has no action penalty (its reward has MBC's terms)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.roa.history_encoder_interval = 0 if self.stage == 1 else 1  # phase 1: never; phase 2: always

    def to_rsl_rl_dict(self, run_name: str = "") -> dict:
        out = super().to_rsl_rl_dict(run_name)
        roa = self.roa
        out["algorithm"].update(
            action_penalty_coef=self.action_penalty_coef, history_encoder_interval=roa.history_encoder_interval,
            roa_reg_coef_start=roa.reg_coef_start, roa_reg_coef_end=roa.reg_coef_end,
            roa_reg_ramp_start=roa.reg_ramp_start, roa_reg_ramp_iterations=roa.reg_ramp_iterations,
            history_encoder_learning_rate=roa.history_encoder_learning_rate,
            estimator_learning_rate=roa.estimator_learning_rate)
        actor = out["actor"]
        actor["history_encoder_cfg"] = {key: actor.pop(f"history_{key}") for key in
                                        ("frame_embed_dim", "conv_channels", "conv_kernels", "conv_strides")}
        return out


# --- the methods -----------------------------------------------------------------------------------------------------
def baseline(stage: int = 1) -> MethodCfg:
    """"Training directly with proprioception and height map": one PPO policy on [o_t, h_t]."""
    return MethodCfg(method="baseline", actor=HeightmapActorCfg(), actor_obs=[PROPRIO, HEIGHTMAP], stage=stage)


def mlith(stage: int = 1) -> MethodCfg:
    """A GRU actor on [o_t, h_t] (rsl-rl's recurrent model and storage)."""
    return MethodCfg(method="mlith", actor=GruActorCfg(), actor_obs=[PROPRIO, HEIGHTMAP], stage=stage,
                     algorithm="mbc_rl.algorithms.recurrent_ppo:RecurrentPPO")


def dual_history(stage: int = 1) -> MethodCfg:
    """Short and long proprio histories apart, plus the height map."""
    return MethodCfg(method="dual_history", actor=DualHistoryActorCfg(), actor_obs=[HISTORY, HEIGHTMAP], stage=stage)


def rma(stage: int = 1) -> RmaCfg:
    """Phase 1 (stage 1): the privileged encoder; phase 2 (stage 2): the adaptation module. Half the budget each."""
    cfg = RmaCfg(method="rma", actor=RmaPolicyCfg(), actor_obs=[*BLIND_ACTOR_OBS, HEIGHTMAP], stage=stage,
                 algorithm="mbc_rl.algorithms.roa_ppo:RoaPPO", phase1_experiment_name="go2_rma" if stage == 2 else None)
    cfg.runner.max_iterations = BUDGET // 2
    return cfg


def mbc_ablation(base: Stage2Cfg, name: str, switches: dict) -> Stage2Cfg:
    """MBC's stage 2 (`base`, the task's) with the ablation's switches, in its own experiment (stage 1 is MBC's)."""
    apply_overrides(base, switches)
    base.runner.experiment_name = f"go2_{name}"
    return base


ABLATIONS = {  # name -> the Stage2Cfg switches ("Comparison" list and "Ablation Studies")
    "mbc_no_reg": {"gate.regularizer": False},  # "Ours w/o Regularizer": lambda_a = 0 (the gate is still logged)
    "mbc_no_vae": {"gate.use_vae": False},  # without the VAE: the penalty on every sample (I_i = 1)
    # stage 2 from a random blind agent (the stage-1 VAE still gates), with all of the budget in stage 2
    "mbc_no_pretrain": {"blind_pretrained": False, "runner.max_iterations": BUDGET},
    "mbc_kl_lr": {"adaptive_lr": True},  # both agents on the KL-adaptive learning rate in stage 2
}
