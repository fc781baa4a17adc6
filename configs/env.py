"""Environment settings of the Go2 legged env: one source of truth for every paper value.

Tables cited are the MBC paper's appendix: "Reward Functions", "Robot Domain Randomizations",
"PPO Parameters in Blind Policy Training" (control rates) and the Experiment Setup section.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from configs.terrain import HeightMapCfg, HeightNoiseCfg, PerceptionFailureCfg, TerrainCfg

JOINT_NAMES = [f"{leg}_{part}_joint" for leg in ("FL", "FR", "RL", "RR") for part in ("hip", "thigh", "calf")]


@dataclass
class SimCfg:
    xml: str = "resources/robots/go2/go2.xml"
    dt: float = 0.005  # PD at 200 Hz (table "PPO Parameters in Blind Policy Training")
    decimation: int = 4  # policy at 50 Hz (same table)
    solver_iterations: int = 10
    ls_iterations: int = 20
    nconmax: int = 64  # contacts per world; raise if the env reports a contact overflow
    njmax: int = 320  # constraint rows per world; raise if the env reports an nefc overflow
    fault_velocity: float = 100.0  # m/s or rad/s in any qvel entry: a blown-up world, reset as a fault
    cone: str = "elliptic"  # friction cone; elliptic made hfield contact blow-ups ~5x rarer than pyramidal (DESIGN.md)
    fault_check_interval: int = 50  # policy steps between (host-synchronising) overflow checks
    use_cuda_graph: bool = True  # capture the decimation loop on CUDA devices


@dataclass
class ControlCfg:
    # legged_gym-style Go2 default pose (shared/reference/go2_facts.md): hip 0, thigh 0.8 / 1.0, calf -1.5
    default_joint_pos: tuple[float, ...] = (0.0, 0.8, -1.5, 0.0, 0.8, -1.5, 0.0, 1.0, -1.5, 0.0, 1.0, -1.5)
    kp: float = 40.0  # the paper's deployment table lists Kp 40
    kd: float = 1.0  # extreme-parkour's value with Kp 40; the paper's "Kd 40" is taken as a typo (DESIGN.md)
    action_scale: float = 0.25
    clip_actions: float = 10.0
    torque_limits: tuple[float, ...] = (23.7, 23.7, 45.43) * 4  # hip, thigh, knee (go2_facts.md)


@dataclass
class InitStateCfg:
    base_height: float = 0.42  # spawn height above the tile platform: clears fully stretched legs (0.45 m hip-to-sole)
    spawn_xy_range: float = 0.5  # m, uniform offset from the tile centre, inside its flat platform
    yaw_range: tuple[float, float] = (-3.14159, 3.14159)  # rad, spawn heading (eval protocols face +x: (0, 0))
    joint_pos_range: tuple[float, float] = (0.5, 1.5)  # x default ("Robot Domain Randomizations")


@dataclass
class CommandsCfg:
    resampling_time: float = 10.0  # s
    heading_command: bool = True  # yaw rate from a heading error (legged_gym)
    heading_stiffness: float = 0.5
    # forward only, as extreme-parkour (whose reward set the paper's table is): backward episodes dragged the
    # up-stairs curriculum down (DESIGN.md, "Commands"); the paper evaluates at 1 m/s forward
    lin_vel_x: tuple[float, float] = (0.0, 1.2)
    lin_vel_y: tuple[float, float] = (0.0, 0.0)  # the paper trains no lateral command
    ang_vel_yaw: tuple[float, float] = (-1.0, 1.0)
    heading: tuple[float, float] = (-3.14159, 3.14159)
    small_command_threshold: float = 0.2  # commands below this are zeroed (teaches standing)


@dataclass
class ObsScales:
    lin_vel: float = 2.0
    ang_vel: float = 0.25
    joint_pos: float = 1.0
    joint_vel: float = 0.05
    command_lin: float = 2.0
    command_yaw: float = 0.25


@dataclass
class ObsNoiseCfg:
    enabled: bool = True
    # uniform noise half-widths on the unscaled quantities (legged_gym's defaults)
    ang_vel: float = 0.2
    gravity: float = 0.05
    joint_pos: float = 0.01
    joint_vel: float = 1.5


@dataclass
class ObsCfg:
    history_length: int = 10  # proprio frames in proprio_history (ROA history encoder input)
    clip: float = 100.0
    scales: ObsScales = field(default_factory=ObsScales)
    noise: ObsNoiseCfg = field(default_factory=ObsNoiseCfg)


@dataclass
class RewardScales:
    """Weights from the table "Reward Functions"; each term is weight * value * policy dt."""

    tracking_lin_vel: float = 1.5
    tracking_ang_vel: float = 0.5
    lin_vel_z: float = -1.0  # listed twice in the table (task and regularisation): counted once
    ang_vel_xy: float = -0.1  # listed twice in the table: counted once
    orientation: float = -0.7
    dof_acc: float = -1.5e-7
    collision: float = -20.0
    action_rate: float = -0.11
    delta_torques: float = -1.0e-7
    torques: float = -1.0e-5
    hip_pos: float = -0.8
    dof_error: float = -0.04
    feet_stumble: float = -2.0
    termination: float = -5.0
    dof_pos_limits: float = -13.0
    # (ours, not in the table) legged_gym's swing-time reward: sum over touchdowns of (air time - 0.5 s). 0 keeps the
    # paper's set, whose blind gait here lifts its feet 2-3 cm and stalls at ~5 cm steps (DESIGN.md, "Foot lift")
    feet_air_time: float = 0.0
    # (ours, not in the table) swing height: each foot's shortfall below `swing_height_target` times its horizontal
    # speed, so a foot may only travel low while it stands. On since session 9: the shipped stage1.pt trained its
    # last 2040 iterations with it, and it beat the paper's set in a same-call A/B (DESIGN.md, "Foot lift"); 0 = off
    feet_clearance: float = -1.0
    # (ours, not in the table; extreme-parkour's feet_edge) each foot in contact within rewards.edge_radius of a drop
    # deeper than rewards.edge_drop (a gap's or pit's rim, not a stair riser), per step: 0 = off (DESIGN.md, "Rewards")
    feet_edge: float = 0.0


@dataclass
class RewardCfg:
    scales: RewardScales = field(default_factory=RewardScales)
    # the table's sigma is 0.25; ours 0.07 with the heading frame below. Up stairs, climbing at 1 m/s instead of 0.85
    # costs 0.17 per second more penalties and earns 0.28 more tracking at 0.10 (sigma 0.15, base frame: 0.09), so
    # the blind agent climbs at 0.96 m/s (was 0.85) and stair MXD goes 17.47 -> 18.98 m
    # (docs/experiments/2026-12-24_stage1_heading_sigma.md; 0.25 -> 0.15: flat 0.90 -> 0.95 m/s,
    # 2026-12-22_sigma_lookahead_ab.md); 0.10 -> 0.07 (stage1.pt 7480 -> 8260, no same-call control: sigma and 780
    # iterations together) 18.98 -> 19.53 m, discrete 87.9 -> 91.8 % (2026-12-24_gpu_protocols_sigma007.md)
    tracking_sigma: float = 0.07
    # the frame the linear-velocity command is tracked in: "base" (legged_gym) or "heading", the world velocity seen
    # from the heading target, so walking off the heading pays nothing: the paper's "will not be rewarded if they fail
    # to follow the desired heading" (DESIGN.md, "Rewards"; needs commands.heading_command). Up stairs the pitched,
    # climbing base reads ~6 % more forward speed than it makes (same record)
    tracking_frame: str = "heading"
    soft_dof_pos_limit: float = 0.9  # fraction of the joint range counted as "inside"
    collision_force_threshold: float = 0.1  # N: a base/head contact counts above this
    stumble_ratio: float = 4.0  # |F_hor| > 4 |F_ver| ("Feet Stumble")
    foot_contact_force: float = 1.0  # N: a foot above this is in contact (feet_air_time; legged_gym)
    air_time_target: float = 0.5  # s: feet_air_time rewards swings longer than this (legged_gym)
    swing_height_target: float = 0.10  # m above the ground below the foot (feet_clearance): clears 0.08 m risers
    # (ours) feet_clearance measures from the highest ground within this many m ahead of the foot (along the base
    # heading, every 0.05 m): a foot nearing a riser must rise above its nose, where the ground right below the foot
    # (0) asks it to clear the lower tread only; 0.1 trained the shipped stage1.pt (2026-12-22_sigma_lookahead_ab.md)
    swing_lookahead: float = 0.1
    # (ours) feet_edge: a stance foot counts when the ground within edge_radius of it falls more than edge_drop, deeper
    # than the 0.15 m stairs and discrete blocks (the blind agent's terrain): the rims of gaps, deep pits and highlands
    edge_drop: float = 0.2
    edge_radius: float = 0.05  # m: about two foot radii (0.022 m) from the rim
    # (ours; legged_gym and extreme-parkour, whose set the table is) clip each living step's total at 0, the termination
    # charged after the clip: unclipped, a robot pressing its head on a riser pays -0.4 a step (collision -20 x dt)
    # and a fall only -0.1 once, so ending the episode paid (DESIGN.md, "Pricing a fall")
    only_positive_rewards: bool = True


@dataclass
class TerminationCfg:
    max_roll: float = 1.3  # rad: the paper's failure rule (Table "Comparison" caption)
    max_pitch: float = 1.3
    base_contact: bool = True
    base_contact_force: float = 1.0  # N
    episode_length_s: float = 20.0


@dataclass
class RandomizationCfg:
    """Ranges from the table "Robot Domain Randomizations", sampled per env at every reset."""

    enabled: bool = True
    added_mass: tuple[float, float] = (0.0, 3.0)  # kg ("[0, 3] x default kg": read as 0..3 kg added)
    com_offset: tuple[float, float] = (-0.2, 0.2)  # the table's "[-0.2, 0.2] x default m", read as x0.1 m (DESIGN.md)
    com_offset_scale: float = 0.1  # m per unit of com_offset
    friction: tuple[float, float] = (0.6, 2.0)
    motor_strength: tuple[float, float] = (0.8, 1.2)
    kp_factor: tuple[float, float] = (0.8, 1.2)
    kd_factor: tuple[float, float] = (0.8, 1.2)
    max_delay_s: float = 0.020  # "System Delay [0, 20] ms", in physics steps
    push_interval_s: float = 8.0
    push_vel_xy: float = 0.5  # m/s


@dataclass
class LeggedEnvCfg:
    sim: SimCfg = field(default_factory=SimCfg)
    control: ControlCfg = field(default_factory=ControlCfg)
    init_state: InitStateCfg = field(default_factory=InitStateCfg)
    commands: CommandsCfg = field(default_factory=CommandsCfg)
    obs: ObsCfg = field(default_factory=ObsCfg)
    rewards: RewardCfg = field(default_factory=RewardCfg)
    termination: TerminationCfg = field(default_factory=TerminationCfg)
    randomization: RandomizationCfg = field(default_factory=RandomizationCfg)
    terrain: TerrainCfg = field(default_factory=TerrainCfg)
    heightmap: HeightMapCfg = field(default_factory=HeightMapCfg)
    heightmap_noise: HeightNoiseCfg = field(default_factory=HeightNoiseCfg)
    perception_failure: PerceptionFailureCfg = field(default_factory=PerceptionFailureCfg)
    seed: int = 0
    episode_log_interval: int = 10  # policy steps between per-term episode reward logs (device-side means)
