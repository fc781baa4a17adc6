"""The methods `train.py --method NAME` trains and `mbc_rl.eval --methods` compares (MBC paper, "Comparison" and
"Ablation Studies"): MBC itself, its four ablations and the four rivals, each a named config
(configs/train.py, configs/methods.py) on one of two runner families:

- "mbc": stage 1 RoaRunner, stage 2 MultiAgentRunner (MBC and its ablations, which share MBC's stage-1 run);
- "policy": PolicyRunner, one PPO agent (Baseline, MLith, Dual-History; RMA in two phases, --stage 1 and 2).

A trained method ships its deployable checkpoint as resources/policies/<dir>/<file> (`shipped_checkpoint`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

POLICIES_DIR = Path(__file__).resolve().parents[1] / "resources" / "policies"


def _task_cfg(task: str, stage: int):
    import envs

    return envs.get_task(task).train_cfg(stage=stage)


def _ablation(name: str) -> Callable[[str, int], object]:
    def cfg(task: str, stage: int):
        from configs.methods import ABLATIONS, mbc_ablation

        return mbc_ablation(_task_cfg(task, stage), name, ABLATIONS[name])
    return cfg


def _rival(name: str) -> Callable[[str, int], object]:
    def cfg(task: str, stage: int):
        import configs.methods

        return getattr(configs.methods, name)(stage)
    return cfg


@dataclass(frozen=True)
class Method:
    name: str
    summary: str  # one line for --help and the table's notes
    family: str  # "mbc" or "policy" (train.py picks the runner)
    stages: tuple[int, ...]  # the --stage values it trains; the first is --stage's default
    train_cfg: Callable[[str, int], object]  # (task, stage) -> its training config
    paper_row: str | None = None  # its row in the paper's comparison table, if it has one
    shipped: str = ""  # resources/policies/<dir>/<file> of its deployable checkpoint
    deploys: tuple[int, ...] = ()  # the stages whose files play and evaluate; () = every stage it trains

    @property
    def deployable_stages(self) -> tuple[int, ...]:
        return self.deploys or self.stages

    def env_stage(self, stage: int, cfg) -> int:
        """The terrain mix (configs/go2_mbc.py) a stage trains on: MBC's by stage, a rival's stage 2 always."""
        return stage if self.family == "mbc" else cfg.env_stage

    def env_overrides(self, cfg) -> dict:
        """What the method changes in the env (a rival's history length); MBC's: nothing."""
        return getattr(cfg, "env_overrides", {})

    def shipped_checkpoint(self, root: Path = POLICIES_DIR) -> Path:
        return root / self.shipped


MBC_STAGES = (1, 2)
METHODS: dict[str, Method] = {m.name: m for m in [  # the order of the paper's comparison table, then the rest
    Method("mbc", "MBC: ROA blind agent (stage 1), then blind + perceptive agents with the VAE gate (stage 2)", "mbc",
           MBC_STAGES, _task_cfg, "Ours", "go2_mbc/stage2.pt"),
    Method("mbc_no_reg", "MBC stage 2 without the cooperation penalty (lambda_a = 0)", "mbc", (2,),
           _ablation("mbc_no_reg"), "Ours w/o Regularizer", "mbc_no_reg/stage2.pt"),
    Method("rma", "RMA: privileged encoder (phase 1, --stage 1), adaptation module (phase 2, --stage 2); map to the "
           "policy", "policy", MBC_STAGES, _rival("rma"), "RMA", "rma/stage2.pt",
           deploys=(2,)),  # phase 1's policy reads the privileged observations: no robot has them
    Method("mlith", "MLith: a GRU actor on proprioception and the height map", "policy", (1,), _rival("mlith"),
           "MLith", "mlith/policy.pt"),
    Method("dual_history", "Dual-History: short and long proprio histories apart, plus the height map", "policy",
           (1,), _rival("dual_history"), "Dual-History", "dual_history/policy.pt"),
    Method("baseline", "Baseline: one PPO policy on proprioception and the height map", "policy", (1,),
           _rival("baseline"), "Baseline", "baseline/policy.pt"),
    Method("mbc_no_vae", "MBC stage 2 without the VAE: the action penalty on every sample", "mbc", (2,),
           _ablation("mbc_no_vae"), None, "mbc_no_vae/stage2.pt"),
    Method("mbc_no_pretrain", "MBC stage 2 from a random blind agent", "mbc", (2,), _ablation("mbc_no_pretrain"),
           None, "mbc_no_pretrain/stage2.pt"),
    Method("mbc_kl_lr", "MBC stage 2 with KL-adaptive learning rates", "mbc", (2,), _ablation("mbc_kl_lr"), None,
           "mbc_kl_lr/stage2.pt"),
]}


def get_method(name: str) -> Method:
    """The method of that name, or a clear error listing the valid ones."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; valid: {', '.join(METHODS)}")
    return METHODS[name]
