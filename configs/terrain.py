"""Terrain, height-map, height-noise and perception-failure settings.

Tables cited are the MBC paper's appendix: "Terrain Parameters and Proportion in Blind Policy
Training" (stage 1), "... in Advanced Perceptual Policy Training" (stage 2), "Heightmap Domain
Randomizations", "Success Rates in Tough Terrains" and the "Comparison" caption (evaluation
layouts). Every (easy, hard) pair is interpolated linearly by a tile's difficulty in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, field

# Tile types; a type's id is its index here (kept per tile by envs.terrain.Terrain).
TERRAIN_TYPES: tuple[str, ...] = (
    "flat", "slope", "stairs_up", "stairs_down", "discrete", "pit", "highland", "gap", "pillars",
)

# Stage 1 (blind): slope 30 %, stairs 60 % (half up, half down), discrete 10 % ("... Blind Policy Training").
STAGE1_MIX: dict[str, float] = {"slope": 0.30, "stairs_up": 0.30, "stairs_down": 0.30, "discrete": 0.10}

# Stage 2: slope 10 %, stairs 60 %, complex 30 % split evenly over pit (half as pits, half as
# highlands, the paper uses both words), gap and pillars ("... Advanced Perceptual Policy Training").
STAGE2_MIX: dict[str, float] = {
    "slope": 0.10, "stairs_up": 0.30, "stairs_down": 0.30,
    "pit": 0.05, "highland": 0.05, "gap": 0.10, "pillars": 0.10,
}


@dataclass
class TerrainCfg:
    type: str = "heightfield"  # "heightfield" (one MuJoCo hfield for the grid) or "plane"
    mix: dict[str, float] = field(default_factory=lambda: dict(STAGE1_MIX))  # type -> column share
    tile_size: float = 8.0  # m, square tiles (legged_gym / mjlab)
    num_rows: int = 10  # difficulty levels, along world x
    num_cols: int = 20  # columns of types, along world y
    # m between height samples: a riser spans one cell, so 0.02 keeps every step face within 2 cm of vertical
    # (81 deg for 0.13 m); at 0.05 a 0.13 m riser was a 69-deg ramp that feet slid up (DESIGN.md, "Vertical risers")
    horizontal_scale: float = 0.02
    # m, the largest side of one hfield geom: the ground is split into blocks because MuJoCo-Warp's hfield collision
    # gave metre-deep bogus contacts on one 60 m field of 0.02 m cells and none on 16 m blocks (DESIGN.md, "Hfield blocks")
    hfield_block_size: float = 16.0
    # box-shaped tiles (stairs, discrete, pit, highland, gap, pillars) as box geoms on a flat hfield: MuJoCo-Warp's hfield
    # contacts at a riser push a foot up or down by the riser's height (DESIGN.md, "Box terrain"); False: all hfield
    boxes: bool = True
    border_size: float = 10.0  # m of flat ground (height 0) around the grid
    base_thickness: float = 1.0  # m of solid hfield below its lowest point (MuJoCo size[3])
    platform_size: float = 2.0  # m, flat square spawn platform at every tile centre
    edge_margin: float = 0.25  # m of flat rim at a tile's edge so neighbouring tiles meet at height 0
    friction: float = 1.0  # sliding friction of the ground (randomised per robot by the env)
    difficulty: float | None = None  # None: row r gets r / (num_rows - 1); a number fixes every tile
    seed: int = 0
    curriculum: bool = True
    max_init_level: int = 5  # initial rows drawn in [0, max_init_level] (legged_gym)

    # "Inclination: [0, 40]" (stage 1 and 2 tables), read as percent grade (rise / run), legged_gym's slope 0.4.
    slope_grade: tuple[float, float] = (0.0, 0.40)
    slope_roughness: float = 0.05  # m, uniform bumps on every second pair of slope columns (legged_gym rough slope)
    slope_roughness_scale: float = 0.2  # m between random bump samples (bilinear in between)
    # "Step Height: [2cm, 15cm]" (stage 1 and 2 tables).
    step_height: tuple[float, float] = (0.02, 0.15)
    # Tread width, drawn uniformly per tile: covers the 0.25 m real stairs and the 0.31 m eval stairs.
    step_width: tuple[float, float] = (0.25, 0.31)
    # "pyramid": steps around the spawn platform, climbed (or descended) in any direction (training tiles);
    # "straight": one flight along +x from row 0's platform through every row, so a course only climbs (stairs_up)
    # or only descends (stairs_down) however far a robot walks (the evaluation courses)
    stairs_layout: str = "pyramid"
    # "Obstacle Height: [3cm, 18cm]" (stage 1 table): each box is +-h or +-h/2 (legged_gym).
    discrete_height: tuple[float, float] = (0.03, 0.18)
    discrete_size: tuple[float, float] = (1.0, 2.0)  # m, box side lengths (legged_gym)
    discrete_density: float = 20.0 / 64.0  # boxes per m^2 (legged_gym: 20 per 8 m tile)
    # "Pit: [0.1m, 0.45m]" (stage 2 table): trench depth for "pit", band height for "highland".
    pit_depth: tuple[float, float] = (0.10, 0.45)
    pit_width: float = 1.0  # m, radial width of the trench / raised band (longer than a Go2)
    pit_offset: float = 0.5  # m from the platform edge to the trench / band
    # "Gap: [0.15m, 0.45m]" (stage 2 table).
    gap_width: tuple[float, float] = (0.15, 0.45)
    gap_depth: float = 1.0  # m, deeper than a Go2 leg so a missed gap is a fall
    gap_spacing: float = 1.5  # m between the inner edges of successive square gap rings
    # "Pillar: size [0.4m, 0.6m], center distance [1.6m, 1.4m]" (stage 2 table): harder = bigger, denser.
    pillar_size: tuple[float, float] = (0.4, 0.6)
    pillar_distance: tuple[float, float] = (1.6, 1.4)
    pillar_height: float = 1.0  # m, taller than the robot: a wall, not a step
    pillar_jitter: float = 0.1  # m, uniform shift of each pillar off its lattice point (no straight corridors)


@dataclass
class HeightMapCfg:
    # Robot-centred, yaw-aligned grid: 1.2 m of look-ahead to see a gap or pillar before stepping in.
    x_range: tuple[float, float] = (-0.6, 1.2)  # m, forward
    y_range: tuple[float, float] = (-0.6, 0.6)  # m, left
    spacing: float = 0.1  # m -> 19 x 13 = 247 points
    nominal_height: float = 0.3  # m, flat ground at this distance below the base reads 0
    clip: float = 1.0  # m
    scale: float = 1.0


@dataclass
class HeightNoiseCfg:
    """Table "Heightmap Domain Randomizations"; every component has its own switch."""

    enabled: bool = True
    hold: bool = True  # "Height map updates delay 100ms": refresh at 10 Hz, hold in between
    update_period_s: float = 0.1
    stagger: bool = True  # per-env random refresh phase (an async mapper), False: all envs together
    base_z: bool = True
    base_z_range: tuple[float, float] = (-0.05, 0.05)  # m, "Robot base Z Noisy", uniform per env per refresh
    gaussian: bool = True
    gaussian_std: float = 0.01  # m, "Height Gaussian Noisy [-0.02, 0.02] m" read as +-2 sigma ...
    gaussian_clip: float = 0.02  # m, ... and clipped there
    spikes: bool = True
    spike_fraction: float = 0.05  # "Height Spike Noisy Proportion 5%", per point per refresh
    spike_magnitude: tuple[float, float] = (0.1, 0.5)  # m, "Height Spike Noisy [0.1, 0.5]", random sign


@dataclass
class PerceptionFailureCfg:
    """When the height map goes dark (all zeros), as when the lidar is covered."""

    mode: str = "none"  # "none", "from_time" (every env off from off_time_s) or "random"
    off_time_s: float = 5.0  # episode time at which "from_time" turns perception off
    fraction: float = 0.2  # "random": share of episodes that lose perception
    start_range_s: tuple[float, float] = (0.0, 20.0)  # "random": failure start, uniform in the episode
    duration_s: float = float("inf")  # "random": failure length (inf: until the episode ends)


def stage1() -> TerrainCfg:
    return TerrainCfg(mix=dict(STAGE1_MIX))


def stage2() -> TerrainCfg:
    return TerrainCfg(mix=dict(STAGE2_MIX))


def _layout(kind: str, num_rows: int, num_cols: int, **params) -> TerrainCfg:
    """One type everywhere with fixed parameters (no curriculum): an evaluation field."""
    return TerrainCfg(mix={kind: 1.0}, num_rows=num_rows, num_cols=num_cols, difficulty=1.0, curriculum=False, **params)


def flat(num_rows: int = 5, num_cols: int = 5) -> TerrainCfg:
    return TerrainCfg(type="plane", mix={"flat": 1.0}, num_rows=num_rows, num_cols=num_cols, curriculum=False)


def slope(grade: float = 0.25, rough: bool = False, num_rows: int = 5, num_cols: int = 5) -> TerrainCfg:
    return _layout("slope", num_rows, num_cols, slope_grade=(grade, grade), slope_roughness=0.05 if rough else 0.0)


def stairs(width: float = 0.31, height: float = 0.13, direction: str = "up", num_rows: int = 5, num_cols: int = 5) -> TerrainCfg:
    """Defaults: the "Comparison" caption's stairs (width 0.31, height 0.13), one straight flight along +x from the
    row-0 platforms: "up" only climbs and "down" only descends for the 4 x 8 m ahead of a row-0 spawn."""
    if direction not in ("up", "down"):
        raise ValueError(f"stairs direction must be 'up' or 'down', got {direction!r}")
    return _layout(f"stairs_{direction}", num_rows, num_cols, step_width=(width, width), step_height=(height, height),
                   stairs_layout="straight")


def discrete(max_height: float = 0.15, num_rows: int = 4, num_cols: int = 16) -> TerrainCfg:
    """Default: the "Comparison" caption's discrete terrain (maximum height 0.15). Robots spawn in row 0 and walk +x,
    so each column is one course: 16 of them, since 5 made the 64-robot protocol 5 courses (DESIGN.md, "Courses that
    do what their names say"); 4 rows hold the 20 m ahead of a spawn."""
    return _layout("discrete", num_rows, num_cols, discrete_height=(max_height, max_height))


def gap(width: float = 0.45, num_rows: int = 5, num_cols: int = 5) -> TerrainCfg:
    """"Success Rates in Tough Terrains" evaluates gaps of 0.35 .. 0.65 m."""
    return _layout("gap", num_rows, num_cols, gap_width=(width, width))


def pit(depth: float = 0.40, num_rows: int = 5, num_cols: int = 5) -> TerrainCfg:
    """"Success Rates in Tough Terrains" evaluates pits of 0.30 .. 0.55 m."""
    return _layout("pit", num_rows, num_cols, pit_depth=(depth, depth))


def highland(height: float = 0.35, num_rows: int = 5, num_cols: int = 5) -> TerrainCfg:
    """Default: the real-world "Experiments Setup" highland (35 cm)."""
    return _layout("highland", num_rows, num_cols, pit_depth=(height, height))


def pillars(size: float = 0.5, distance: float = 1.5, num_rows: int = 5, num_cols: int = 5) -> TerrainCfg:
    """"Success Rates in Tough Terrains" evaluates size/distance 0.4/1.6 .. 0.7/1.3 m."""
    return _layout("pillars", num_rows, num_cols, pillar_size=(size, size), pillar_distance=(distance, distance))
