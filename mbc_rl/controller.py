"""The full MBC controller for play, evaluation and export: both agents on their deploy paths, the summed action,
the env's action -> joint-target formula, and the frozen stage-1 VAE as a read-out of the perception gate.

Per control step (50 Hz), for N robots at once:

    a_blind  = blind(o_t, proprio_history, a_percep_{t-1})    history encoder + velocity estimator, no privileged input
    a_percep = percep(o_t, h_t, a_blind)                      h_t = zeros when perception is down
    a_t      = a_blind + a_percep                             what the robot applies
    q_target = default_joint_pos + action_scale * clip(a_t, -clip_actions, clip_actions)
    E_t      = VAE reconstruction error of h_t, familiar = the gate's test (E_t <= tau, and the tallest edge <= edge_tau
               when the checkpoint has one; logged only: the gate acts in training)

`MbcController` holds a_percep_{t-1} per robot (`begin(n)`, `reset_envs(dones)`); the stateless network part is
`DeployController` (mbc_rl/export.py writes it as TorchScript and ONNX). Sources: a stage-2 checkpoint (both agents),
a stage-1 checkpoint (the blind agent with a perceptive agent that outputs exactly zero) or a fresh random init.
A comparison method's checkpoint (mbc_rl/methods.py) loads as a `PolicyController`: the same contract, its one
policy's action applied, its state (a GRU's hidden state) fed back in place of a_percep, no VAE read-out.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn
from tensordict import TensorDict

from configs.env import ControlCfg
from mbc_rl.agent_obs import summed_action
from mbc_rl.algorithms.perception_gate import PerceptionGate
from mbc_rl.checkpoint import CHECKPOINT_FORMAT, MULTI_AGENT_FORMAT, POLICY_FORMAT, build_actor, load_blind_agent, \
    load_checkpoint, zero_obs
from mbc_rl.modules.heightmap_vae import HeightmapVAE
from mbc_rl.modules.mbc_policy import MbcDeployPolicy, load_mbc_policy
from mbc_rl.obs_layout import BLIND_ACTION, BLIND_ACTION_NOW, HEIGHTMAP, HISTORY, PERCEP_ACTION, PRIV_ENV, \
    PRIVILEGED, PROPRIO, PROPRIO_DIM

SHIPPED_DIR = Path(__file__).resolve().parents[1] / "resources" / "policies" / "go2_mbc"  # scripts/ship_policy.py
DEPLOY_INPUTS = MbcDeployPolicy.INPUTS
DEPLOY_OUTPUTS = ("joint_targets", "actions", "a_percep")
BLIND_ONLY = "blind agent only"  # in the source of a stage-1 checkpoint's controller (scripts/write_results.py reads it)


class DeployController(nn.Module):
    """Stateless: (proprio, proprio_history, heightmap, last_a_percep) -> (joint_targets, actions, a_percep).

    Feed `a_percep` back as `last_a_percep` at the next step (zeros at an episode start). A comparison method's
    policy (`MethodDeployPolicy`) has the same signature, its inputs and outputs named by the policy."""

    __jit_unused_properties__ = ["input_names", "output_names"]  # export metadata, not part of the graph

    def __init__(self, policy: MbcDeployPolicy, control: ControlCfg) -> None:
        super().__init__()
        self.policy = policy
        self.register_buffer("default_joint_pos", torch.tensor(control.default_joint_pos, dtype=torch.float32))
        self.action_scale = float(control.action_scale)
        self.clip_actions = float(control.clip_actions)

    def forward(self, proprio: torch.Tensor, proprio_history: torch.Tensor, heightmap: torch.Tensor,
                last_a_percep: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        actions, a_percep = self.policy(proprio, proprio_history, heightmap, last_a_percep)
        return self.joint_targets(actions), actions, a_percep

    def joint_targets(self, actions: torch.Tensor) -> torch.Tensor:
        """The env's own formula (LeggedEnv.step): clip, scale, offset from the default pose."""
        return self.default_joint_pos + self.action_scale * torch.clamp(actions, -self.clip_actions, self.clip_actions)

    @property
    def input_names(self) -> list[str]:
        return list(self.policy.INPUTS)

    @property
    def output_names(self) -> list[str]:
        return ["joint_targets", *self.policy.OUTPUTS]

    @property
    def state_dim(self) -> int:
        """Width of what is fed back (MBC: a_percep; a comparison method: its state)."""
        return self.policy.input_dims[-1]

    def dummy_inputs(self, batch: int = 1) -> tuple[torch.Tensor, ...]:
        proprio, history, heightmap, last = self.policy.get_dummy_inputs()
        return tuple(x.expand(batch, -1).contiguous().to(self.default_joint_pos.device)
                     for x in (proprio, history, heightmap, last))


@dataclass
class ControllerStep:
    """One control step for N robots (all [N, 12] except recon_error and familiar [N])."""

    actions: torch.Tensor
    a_blind: torch.Tensor
    a_percep: torch.Tensor
    joint_targets: torch.Tensor
    recon_error: torch.Tensor
    familiar: torch.Tensor


class Controller(nn.Module):
    """A deploy module and the state it feeds back per robot: `begin(n)`, then `act(obs)` each step and
    `reset_envs(dones)` after each env step."""

    tau: float | None = None  # the VAE threshold of the gate read-out (MBC only)
    path: Path | None = None  # the checkpoint file controller_from_args resolved and loaded (None: random init)

    def __init__(self, deploy: DeployController, obs_shapes: dict[str, tuple], source: str,
                 env_overrides: dict | None = None) -> None:
        super().__init__()
        self.deploy = deploy.eval()
        self.obs_shapes = {k: tuple(v) for k, v in obs_shapes.items()}
        self.source = source
        self.env_overrides = dict(env_overrides or {})  # what the method changed in the env (its history length)
        self.last_state: torch.Tensor | None = None
        # the perceptive agent's share of the summed action: 1 as trained; 0 switches it off (an MBC ablation,
        # play.py --percep-off-after-drop); other values are a probe (scripts/curriculum_check.py --percep-scale)
        self.percep_scale = 1.0

    @property
    def device(self) -> torch.device:
        return self.deploy.default_joint_pos.device

    def begin(self, num_envs: int) -> None:
        """Start N fresh episodes: the fed-back state zero, both agents on as trained."""
        self.last_state = torch.zeros(num_envs, self.deploy.state_dim, device=self.device)
        self.percep_scale = 1.0

    def check_obs(self, obs: TensorDict) -> None:
        """A clear error when the env's observation groups differ from the ones the agents were built for."""
        for key in (PROPRIO, HISTORY, HEIGHTMAP):
            want, got = self.obs_shapes[key], tuple(obs[key].shape[1:])
            if want != got:
                raise ValueError(f"observation '{key}' is {got} but the controller ({self.source}) expects {want}: "
                                 "evaluate with the env settings it was trained with")

    def run_deploy(self, obs: TensorDict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(joint_targets, actions, state) of the deploy module on this step's observation and the last state."""
        if self.last_state is None or self.last_state.shape[0] != obs.batch_size[0]:
            self.begin(obs.batch_size[0])
        return self.deploy(obs[PROPRIO], obs[HISTORY], obs[HEIGHTMAP], self.last_state)

    def reset_envs(self, dones: torch.Tensor) -> None:
        """Episodes that ended start again with a zero state."""
        if self.last_state is not None:
            self.last_state = torch.where(dones.view(-1, 1).bool(), 0.0, self.last_state)


class MbcController(Controller):
    """Both agents; the fed-back state is a_percep_{t-1} (`last_a_percep`)."""

    def __init__(self, deploy: DeployController, vae: HeightmapVAE, tau: float, obs_shapes: dict[str, tuple],
                 source: str, edge_tau: float | None = None, grid: tuple[int, int] | None = None) -> None:
        super().__init__(deploy, obs_shapes, source)
        self.vae = vae.freeze()
        self.gate = PerceptionGate(self.vae, float(tau), "vae", edge_tau=edge_tau, grid=grid)  # training's test

    @property
    def tau(self) -> float:
        return self.gate.tau

    @property
    def last_a_percep(self) -> torch.Tensor | None:
        return self.last_state

    @torch.no_grad()
    def act(self, obs: TensorDict) -> ControllerStep:
        targets, actions, a_percep = self.run_deploy(obs)
        a_blind = actions - a_percep
        if self.percep_scale != 1.0:  # the robot applies, and the blind agent sees, the scaled a_percep (0: off)
            a_percep = self.percep_scale * a_percep
            actions = summed_action(a_blind, a_percep)
            targets = self.deploy.joint_targets(actions)
        self.last_state = a_percep
        errors = self.vae.reconstruction_error(obs[HEIGHTMAP])
        return ControllerStep(actions=actions, a_blind=a_blind, a_percep=a_percep, joint_targets=targets,
                              recon_error=errors, familiar=self.gate.familiar(obs[HEIGHTMAP], errors))


class PolicyController(Controller):
    """A comparison method's one policy: its action is all of the action (recorded as a_blind, a_percep zero); no
    VAE, so no gate read-out (E = 0, never familiar)."""

    @torch.no_grad()
    def act(self, obs: TensorDict) -> ControllerStep:
        targets, actions, self.last_state = self.run_deploy(obs)
        none = torch.zeros(actions.shape[0], device=actions.device)
        return ControllerStep(actions=actions, a_blind=actions, a_percep=torch.zeros_like(actions),
                              joint_targets=targets, recon_error=none, familiar=none.bool())


# --- construction ---------------------------------------------------------------------------------------------------
def control_cfg_for(checkpoint: str | os.PathLike | None, task: str = "go2_mbc") -> ControlCfg:
    """The control settings the policy was trained with: the run's env_cfg.json (train.py writes it) if there is
    one beside the checkpoint, else the task's defaults."""
    import envs

    control = envs.make_env_cfg(task).control
    saved = Path(checkpoint).parent / "env_cfg.json" if checkpoint is not None else None
    if saved is not None and saved.is_file():
        values = json.loads(saved.read_text()).get("control", {})
        control = ControlCfg(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
    return control


def obs_shapes_for(task: str = "go2_mbc") -> dict[str, tuple[int, ...]]:
    """Observation group shapes of a task's default env, without building it (the heightmap grid by the sensor's
    own axis rule: round(span / spacing) + 1 points per axis)."""
    import envs

    cfg = envs.make_env_cfg(task)
    h = cfg.heightmap
    points = [int(round((hi - lo) / h.spacing)) + 1 for lo, hi in (h.x_range, h.y_range)]
    return {PROPRIO: (PROPRIO_DIM,), HISTORY: (PROPRIO_DIM * cfg.obs.history_length,), PRIVILEGED: (PRIV_ENV.stop,),
            HEIGHTMAP: (points[0] * points[1],)}


def _agent_obs(obs_shapes: dict[str, tuple], num_actions: int, device: torch.device) -> TensorDict:
    """A one-row TensorDict with every key either actor reads (the agents' action groups included)."""
    actions = {PERCEP_ACTION: (num_actions,), BLIND_ACTION: (num_actions,), BLIND_ACTION_NOW: (num_actions,)}
    return zero_obs({**obs_shapes, **actions}, device)


def _build_actor(agent_cfg: dict, obs: TensorDict, num_actions: int, device: torch.device, **extra) -> nn.Module:
    return build_actor(agent_cfg, obs, num_actions, device, **extra).eval()


def random_controller(obs_shapes: dict[str, tuple] | None = None, device: str | torch.device = "cpu",
                      seed: int = 0, task: str = "go2_mbc") -> MbcController:
    """Both agents freshly initialised with the stage-2 architecture (for tests and demos before training). The
    perceptive agent's usual zero-initialised head is replaced by a random one so both paths act; tau = the paper's
    threshold (0.08) on an untrained VAE."""
    from configs.train import train_cfg

    device = torch.device(device)
    obs_shapes = obs_shapes or obs_shapes_for(task)
    cfg = train_cfg(stage=2)
    rsl = cfg.to_rsl_rl_dict()
    torch.manual_seed(seed)
    obs = _agent_obs(obs_shapes, 12, device)
    blind = _build_actor(rsl, obs, 12, device)
    percep = _build_actor(rsl["percep"], obs, 12, device, zero_init_output=False)
    vae = HeightmapVAE(obs_shapes["heightmap"][0], cfg.blind.vae.latent_dim, cfg.blind.vae.hidden_dims,
                       cfg.blind.vae.activation).to(device)
    deploy = DeployController(MbcDeployPolicy(blind, percep), control_cfg_for(None, task)).to(device)
    return MbcController(deploy, vae, cfg.blind.vae.tau_paper, obs_shapes, source=f"random init (seed {seed})")


def load_policy_controller(state: dict, path: str | os.PathLike, device: torch.device,
                           control: ControlCfg) -> PolicyController:
    """A comparison method's checkpoint: its actor on its deploy path (RMA: the adaptation module's)."""
    cfg = state["train_cfg"]
    if cfg["algorithm"].get("history_encoder_interval") == 0:  # a phase-1 file: the adaptation module is untrained
        raise ValueError(f"{path} is {cfg['method']}'s phase 1 (privileged encoder): deploy its phase 2 "
                         f"(fix: python train.py --method {cfg['method']} --stage 2)")
    actor = _build_actor(cfg, zero_obs(state["obs_shapes"], device), state["num_actions"], device)
    actor.load_state_dict(state["actor_state_dict"])
    deploy = DeployController(actor.as_jit().to(device).eval(), control).to(device)
    source = f"{cfg['method']} checkpoint {path} (iteration {state['iter']})"
    return PolicyController(deploy, state["obs_shapes"], source, env_overrides=cfg.get("env_overrides"))


def load_controller(path: str | os.PathLike, device: str | torch.device = "cpu", task: str = "go2_mbc") -> Controller:
    """From a stage-2 checkpoint (both agents), a stage-1 checkpoint (blind agent, a_percep = 0 exactly) or a
    comparison method's checkpoint."""
    device = torch.device(device)
    state = load_checkpoint(path, map_location=device)
    fmt = state.get("format")
    control = control_cfg_for(path, task)
    if fmt == MULTI_AGENT_FORMAT:
        policy = load_mbc_policy(path, device)
        tau = state["tau"] if state.get("tau") is not None else state["vae_tau"]
        edge_tau = state.get("edge_tau")  # the gate stage 2 trained with (None: E alone)
        source = f"stage-2 checkpoint {path} (iteration {state['iter']})"
    elif fmt == POLICY_FORMAT:
        return load_policy_controller(state, path, device, control)
    elif fmt == CHECKPOINT_FORMAT:
        from configs.train import train_cfg

        blind = load_blind_agent(path, device)
        obs = _agent_obs(state["obs_shapes"], state["num_actions"], device)
        # the stage-2 perceptive actor with its zero-initialised head: a_percep = 0 exactly, the blind agent alone
        percep = _build_actor(train_cfg(stage=2).to_rsl_rl_dict()["percep"], obs, state["num_actions"], device,
                              zero_init_output=True)
        policy, tau = MbcDeployPolicy(blind.actor.eval(), percep).to(device).eval(), blind.tau
        edge_tau = state.get("vae_edge_tau")
        source = f"stage-1 checkpoint {path} (iteration {state['iter']}; {BLIND_ONLY})"
    else:
        raise ValueError(f"{path}: not an mbc checkpoint (format {fmt!r}; expected {MULTI_AGENT_FORMAT} from "
                         f"train.py --stage 2, {CHECKPOINT_FORMAT} from --stage 1 or {POLICY_FORMAT} from --method)")
    if tau is None:
        raise ValueError(f"{path} has no VAE threshold tau")
    vae = HeightmapVAE.from_state(state, device)
    deploy = DeployController(policy, control).to(device)
    grid = state.get("vae_map_grid")
    return MbcController(deploy, vae, tau, state["obs_shapes"], source=source,
                         edge_tau=edge_tau if grid is not None else None, grid=grid)


def no_policy_message(log_dir: str = "logs") -> str:
    return (f"no policy: none given (--checkpoint PATH or --run NAME) and none shipped in {SHIPPED_DIR}.\n"
            "Train one (stage 1, then stage 2 from it):\n"
            "  python train.py --task go2_mbc --stage 1 --num-envs 4096 --device cuda\n"
            "  python train.py --task go2_mbc --stage 2 --num-envs 4096 --device cuda\n"
            f"then pass --run NAME (a run under {log_dir}/) or --checkpoint "
            f"{log_dir}/go2_mbc_stage2/<run>/model_<k>.pt (a stage-1 model_<k>.pt\n"
            "runs the blind agent alone), or ship one with\n"
            "  python scripts/ship_policy.py logs/go2_mbc_stage2/<run>/model_<k>.pt --stage 2 --card NAME\n"
            "Without training: --random-init runs a freshly initialised controller.")


def find_checkpoint(checkpoint: str | None, run: str | None, log_dir: str = "logs") -> Path:
    """--checkpoint PATH, else --run NAME (newest model of that run, stage 2 first, then stage 1), else the
    shipped policy; FileNotFoundError with the train commands when there is none."""
    from mbc_rl.checkpoint import resolve_checkpoint

    if checkpoint is not None:
        if not Path(checkpoint).is_file():
            raise FileNotFoundError(f"--checkpoint {checkpoint}: no such file")
        return Path(checkpoint)
    if run is not None:
        for experiment in ("go2_mbc_stage2", "go2_mbc"):
            try:
                return resolve_checkpoint(log_dir, experiment, run_name=run)
            except FileNotFoundError:
                continue
        raise FileNotFoundError(f"--run {run}: no run of that name with a checkpoint under {log_dir}/go2_mbc_stage2 "
                                f"or {log_dir}/go2_mbc")
    shipped = shipped_policy()
    if shipped is not None:
        return shipped
    raise FileNotFoundError(no_policy_message(log_dir))


def shipped_policy(directory: Path | None = None) -> Path | None:
    """The shipped policy: the manifest's stage-2 file (both agents), else its stage-1 file (blind agent)."""
    directory = SHIPPED_DIR if directory is None else directory
    manifest = directory / "manifest.json"
    if not manifest.is_file():
        return None
    entries = json.loads(manifest.read_text())
    for stage in ("stage2", "stage1"):
        if stage in entries and (directory / entries[stage]["file"]).is_file():
            return directory / entries[stage]["file"]
    return None


# --- the command line shared by play.py and mbc_rl.eval -------------------------------------------------------------
def add_controller_args(parser) -> None:
    """--checkpoint | --run | --random-init, and --log-dir: where the controller comes from."""
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--checkpoint", default=None, help="a stage-2 (or stage-1: blind only) model_<k>.pt")
    source.add_argument("--run", default=None, help="newest checkpoint of this run name under --log-dir")
    source.add_argument("--random-init", action="store_true", help="a freshly initialised controller (no training)")
    parser.add_argument("--log-dir", default="logs")


def controller_from_args(args, tag: str) -> Controller:
    """The controller the arguments name (default: the shipped policy); a clear exit when there is none."""
    if torch.device(args.device).type == "cpu":
        torch.set_num_threads(1)  # torch's threads contend with Warp's CPU kernels: 1 thread is ~2.5x faster here
    if args.random_init:
        return random_controller(device=args.device, task=args.task, seed=args.seed)
    try:
        path = find_checkpoint(args.checkpoint, args.run, args.log_dir)
        controller = load_controller(path, args.device, args.task)
    except FileNotFoundError as error:
        raise SystemExit(f"[{tag}] {error}") from None
    controller.path = path  # resolved once: with --run, training may write a newer file while this one runs
    return controller
