"""Go2 environments on MuJoCo-Warp and their task registry."""

from envs.legged_env import PRIV_ENV, PRIV_LIN_VEL, PROPRIO_DIM, LeggedEnv
from envs.registry import get_task, list_tasks, make_env, make_env_cfg, register

from configs import go2_flat, go2_mbc

register("go2_mbc", LeggedEnv, go2_mbc.env_cfg, go2_mbc.train_cfg)
register("go2_flat", LeggedEnv, go2_flat.env_cfg, go2_flat.train_cfg)

__all__ = ["LeggedEnv", "PRIV_ENV", "PRIV_LIN_VEL", "PROPRIO_DIM", "get_task", "list_tasks", "make_env",
           "make_env_cfg", "register"]
