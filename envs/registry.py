"""The task registry, legged_gym style: a name -> (env class, env config factory, train config factory)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from configs.overrides import apply_overrides


@dataclass
class Task:
    env_class: type
    env_cfg: Callable[..., Any]  # factory: env_cfg(stage=...) -> a fresh LeggedEnvCfg
    train_cfg: Callable[..., Any]  # factory: train_cfg(stage=...) -> a fresh training config


_TASKS: dict[str, Task] = {}


def register(name: str, env_class: type, env_cfg: Callable[..., Any], train_cfg: Callable[..., Any]) -> None:
    if name in _TASKS:
        raise KeyError(f"task '{name}' is already registered")
    _TASKS[name] = Task(env_class, env_cfg, train_cfg)


def list_tasks() -> list[str]:
    return sorted(_TASKS)


def get_task(name: str) -> Task:
    if name not in _TASKS:
        raise KeyError(f"unknown task '{name}'; registered tasks: {', '.join(list_tasks())}")
    return _TASKS[name]


def make_env_cfg(name: str, stage: int = 1, **overrides: Any) -> Any:
    """A fresh env config of the task for a training stage, with dotted-key overrides applied."""
    return apply_overrides(get_task(name).env_cfg(stage=stage), overrides)


def make_env(name: str, num_envs: int, device: str = "cpu", stage: int = 1, cfg: Any = None, **overrides: Any):
    """Build a registered task's env: `make_env("go2_mbc", 4096, "cuda", stage=2, **{"terrain.num_rows": 5})`."""
    task = get_task(name)
    cfg = apply_overrides(cfg if cfg is not None else task.env_cfg(stage=stage), overrides)
    return task.env_class(cfg, num_envs=num_envs, device=device)
