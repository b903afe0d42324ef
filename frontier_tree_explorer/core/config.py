"""The one configuration schema: typed dataclasses, flat dotted names, validation in one place.

Every way of configuring the package reads this schema: the core (``ExplorerConfig()``), the
headless simulator (``--params FILE``), the ROS nodes (one ROS parameter per dotted name, with its
default taken from here) and ``config/*.yaml`` (the same dotted names under ``ros__parameters``).
``ExplorerConfig.from_flat({'grid.resolution': 0.1})`` builds a config; ``validate`` raises
``ConfigError`` naming the first bad value.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import yaml

from frontier_tree_explorer.core.errors import ConfigError

STRATEGIES = ('bfs', 'dfs', 'nearest')
BFS_FALLBACKS = ('depth', 'nearest')
CMD_VEL_TYPES = ('twist', 'twist_stamped')


@dataclasses.dataclass
class RobotConfig:
    """The P3-DX body and its motion limits."""

    radius: float = 0.27  # circumscribed radius [m]
    inflation_margin: float = 0.08  # extra clearance kept from obstacles when planning [m]
    max_linear_speed: float = 0.4  # exploration speed [m/s] (P3-DX top speed 1.2)
    max_angular_speed: float = 1.0  # [rad/s]
    max_linear_accel: float = 0.5  # [m/s^2]
    max_angular_accel: float = 1.5  # [rad/s^2]


@dataclasses.dataclass
class ScanConfig:
    """The two scanners as the core sees them (mounting poses in the robot frame)."""

    front_mount: list[float] = dataclasses.field(default_factory=lambda: [0.13, 0.0, 0.0])
    rear_mount: list[float] = dataclasses.field(default_factory=lambda: [-0.13, 0.0, math.pi])
    max_range: float = 8.0  # readings beyond this are not points [m]
    clear_out_of_range: bool = True  # a reading with no return clears free space to max_range


@dataclasses.dataclass
class GridConfig:
    """Local log-odds occupancy grids (§3.1)."""

    resolution: float = 0.05  # cell side [m]
    margin: float = 1.0  # local grid half-side = scan.max_range + margin [m]
    log_odds_occupied: float = 0.85  # added at a beam's end
    log_odds_free: float = -0.4  # added along a beam
    log_odds_min: float = -4.0
    log_odds_max: float = 4.0
    occupied_probability: float = 0.65  # P(O) above this: occupied
    free_probability: float = 0.42  # P(O) below this: free (one beam through a cell: 0.40)


@dataclasses.dataclass
class FrontierConfig:
    """Frontier detection and polar-histogram segmentation into frontier nodes (§3.1)."""

    bin_width_deg: float = 5.0  # polar histogram bin [deg]
    min_group_cells: int = 16  # shorter groups (extent, 0.8 m) are dropped
    standoff: float = 0.5  # the representative point stands this far inside free space [m]


@dataclasses.dataclass
class LoopClosingConfig:
    """Loop-closing detection by direction histogram and ICP (§3.2)."""

    # candidate if the best D_B is below this (eq. 2). The paper's 0.12 passed no revisit on
    # nav2/depot (pillars and shelves: revisits within 1.5 m at a median of 0.21), 6 % on
    # aws_small_house, a quarter to a half on three more maps; 0.3 passes 93 % on the depot and
    # 99-100 % on the others; ICP and the ratio (eq. 3) still decide
    # (bench/calibrate_histogram_gate.py; docs/RESULTS.md, twenty-seventh session)
    max_bhattacharyya: float = 0.3
    min_matching_ratio: float = 0.85  # loop closing if Cor exceeds this (eq. 3)
    correspondence_distance: float = 0.1  # a point pair closer than this corresponds [m]
    voxel_pyramid: list[float] = dataclasses.field(
        default_factory=lambda: [0.5, 0.25, 0.1, 0.05]
    )  # kiss-icp voxel sizes, coarse to fine [m]
    max_candidates: int = 5  # ICP runs on at most this many histogram candidates
    max_candidate_distance: float = 4.0  # skip candidates farther by the tree [m]
    max_translation_correction: float = 1.5  # reject a match this far from the estimate [m]
    max_rotation_correction: float = 0.5  # reject a match this far off in heading [rad]
    min_tracking_ratio: float = 0.75  # localization while moving accepts Cor above this (eq. 3)
    max_tracking_translation: float = 0.5  # ... and no farther than this from odometry [m]
    max_tracking_rotation: float = 0.2  # ... and no more off in heading than this [rad]


@dataclasses.dataclass
class KnownConfig:
    """The entropy test of eq. 5 that marks children inside known space as explored."""

    entropy_window: int = 7  # side of the square window W [cells]
    entropy_limit: float = 5.0  # H summed over W below this: known [nats]
    # Beyond the paper, off by default: a target from which a 360 degree scan could see less
    # unknown area than this (``grid.visible_unknown`` on the global map) is not visited
    # [m^2]; 0 visits all. At 1 m^2 BFS drove 19 % less on the benchmark set at the same
    # completeness (config/short_travel.yaml), but DFS 36 % less on the hall, where BFS then
    # lost its lead, and DFS lost completeness (docs/RESULTS.md, twenty-fourth session)
    min_view_gain: float = 0.0


@dataclasses.dataclass
class RefineConfig:
    """The final map's pose-graph refinement (``core/pose_graph.py``; beyond the paper)."""

    enabled: bool = True  # off: the final map is drawn at the IEKF-corrected poses
    max_pair_distance: float = 6.0  # match every two visited nodes closer than this [m]
    min_ratio: float = 0.5  # accept a pair's match with Cor (eq. 3) above this, or ...
    min_consistent_points: int = 100  # ... with this many points matched each way, and ...
    min_consistency: float = 0.9  # ... this share of matched / (matched + seen through)
    max_correction_m: float = 0.3  # ... within this of the current relative pose [m]
    max_correction_rad: float = 0.1  # ... and this in heading [rad]
    rounds: int = 2  # match and solve this often, each round's ICP from the last one's poses
    workers: int = 0  # processes that match the pairs (0: one per core; 1: this process only)
    # match the pairs while exploring, in a process of their own (when workers allows two)
    match_ahead: bool = True
    voxel_pyramid: list[float] = dataclasses.field(
        default_factory=lambda: [0.25]
    )  # a pair's kiss-icp voxel sizes [m], coarse to fine, then point-to-line ICP
    # keyframes: scans kept between nodes, with odometry between them (the headless runner
    # localizes at each; the ROS node and the bag replay keep them at the odometry estimate)
    keyframe_spacing: float = 2.0  # keep one every this much driving [m]
    keyframe_node_matches: int = 4  # match each with this many nearest nodes (0: no keyframes)
    keyframe_matches: int = 2  # ... and with this many nearest other keyframes
    keyframe_radius: float = 6.0  # ... within this distance [m]


@dataclasses.dataclass
class OdometryNoiseConfig:
    """Odometry noise model: the covariance of actual edges, and the simulator's noise."""

    # Defaults: a calibrated P3-DX (about 2 % of distance; about 1.4 degrees per full turn);
    # over a 40 m hall that is metres of drift, which loop closing has to remove.
    translation_per_m: float = 0.02  # std of translation error per sqrt(m) travelled [m/sqrt(m)]
    rotation_per_m: float = 0.005  # std of heading error per sqrt(m) travelled [rad/sqrt(m)]
    rotation_per_rad: float = 0.01  # std of heading error per sqrt(rad) turned [rad/sqrt(rad)]


@dataclasses.dataclass
class ExploreConfig:
    """Target selection."""

    strategy: str = 'bfs'  # bfs | dfs | nearest
    bfs_fallback: str = 'nearest'  # BFS rule 3: nearest node | depth (shallowest, DESIGN §2.9)
    induce_from_last_sibling: bool = True  # BFS: match the parent's map from its last child first
    # BFS: a parent with one visited child takes the child's map without the return: one edge
    # out is no loop (README, Configuration); off: the robot drives back as the paper does
    merge_only_child: bool = True
    # BFS, when the last sibling's match fails: close the parent's loop from a keyframe taken
    # near the parent (``Explorer._induce_from_keyframe``). Off: hall BFS 587.7 -> 555.9 m,
    # shorter than DFS on 10 of 10, but the benchmark set's final maps 123 -> 119 of 140 at 0.99
    # (lab_a 6 -> 4; docs/RESULTS.md, twentieth session)
    induce_from_keyframes: bool = False
    # "nearest" targets by the robot's distance on its current local map (the tree's edge
    # distances, node to node, where the map does not reach) instead of along the tree's edges.
    # Off by default: on the hall it shortened DFS by 2 %, not BFS, and made decisions slower
    # (docs/RESULTS.md, eighteenth session)
    map_distances: bool = False
    max_steps: int = 400  # decision steps before giving up
    potential_scale: float = 3.0  # nearest-frontier cost weight on distance (explore_lite)
    gain_scale: float = 1.0  # nearest-frontier cost weight on frontier size (explore_lite)
    min_frontier_size: float = 0.75  # nearest-frontier: smaller frontiers dropped [m]


@dataclasses.dataclass
class SimConfig:
    """The 2D simulator and the fake robot."""

    scanner_fov_deg: float = 240.0  # field of view of each scanner [deg]
    scanner_beams: int = 682
    scanner_max_range: float = 8.0  # [m]
    range_noise_std: float = 0.01  # [m]
    odometry_noise: bool = True  # off: odometry equals ground truth
    seed: int = 0
    dt: float = 0.05  # integration step [s]
    scan_rate: float = 10.0  # [Hz]


@dataclasses.dataclass
class NodeConfig:
    """The ROS explorer node: topics, command type, watchdog, collision guard."""

    cmd_vel_type: str = 'twist'  # twist | twist_stamped
    goals_only: bool = False  # publish goal_pose and wait for arrival (drive with Nav2)
    sensor_timeout: float = 0.5  # zero velocity when a scan or odometry is older [s]
    collision_distance: float = 0.35  # stop and replan when an obstacle is this near ahead [m]
    goal_tolerance: float = 0.15  # arrived within this distance [m]
    status_period: float = 2.0  # progress log and status rate [s]
    output_dir: str = 'exploration_output'
    frame_id: str = 'map'
    autostart: bool = True


@dataclasses.dataclass
class ExplorerConfig:
    """All sections; the dotted names are ``section.field``."""

    robot: RobotConfig = dataclasses.field(default_factory=RobotConfig)
    scan: ScanConfig = dataclasses.field(default_factory=ScanConfig)
    grid: GridConfig = dataclasses.field(default_factory=GridConfig)
    frontier: FrontierConfig = dataclasses.field(default_factory=FrontierConfig)
    loop_closing: LoopClosingConfig = dataclasses.field(default_factory=LoopClosingConfig)
    known: KnownConfig = dataclasses.field(default_factory=KnownConfig)
    refine: RefineConfig = dataclasses.field(default_factory=RefineConfig)
    odometry_noise: OdometryNoiseConfig = dataclasses.field(default_factory=OdometryNoiseConfig)
    explore: ExploreConfig = dataclasses.field(default_factory=ExploreConfig)
    sim: SimConfig = dataclasses.field(default_factory=SimConfig)
    node: NodeConfig = dataclasses.field(default_factory=NodeConfig)

    def __post_init__(self) -> None:
        validate(self)

    @classmethod
    def from_flat(cls, values: dict[str, Any]) -> ExplorerConfig:
        """Build a config from ``{'section.field': value}``; unknown names raise ConfigError."""
        sections: dict[str, dict[str, Any]] = {}
        fields = flat_fields()
        for name, value in values.items():
            if name not in fields:
                msg = f'unknown parameter {name!r}'
                raise ConfigError(msg)
            section, field = name.split('.', 1)
            sections.setdefault(section, {})[field] = _coerce(name, value, fields[name])
        built = {}
        for f in dataclasses.fields(cls):
            section_cls = f.default_factory  # type: ignore[misc]
            built[f.name] = section_cls(**sections.get(f.name, {}))
        return cls(**built)

    @classmethod
    def from_yaml(cls, path: str | Path, node_name: str | None = None) -> ExplorerConfig:
        """Read a ROS parameter file (``<node or /**>: ros__parameters: {...}``) or a mapping."""
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            msg = f'cannot read parameter file {path}: {exc}'
            raise ConfigError(msg) from exc
        return cls.from_flat(parameters_from_yaml(data, node_name))

    def to_flat(self) -> dict[str, Any]:
        """Return ``{'section.field': value}`` for every parameter."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            section = getattr(self, f.name)
            for g in dataclasses.fields(section):
                out[f'{f.name}.{g.name}'] = getattr(section, g.name)
        return out

    def replace(self, **flat: Any) -> ExplorerConfig:
        """Return a copy with some dotted names (``grid__resolution=0.1`` or a dict) changed."""
        values = self.to_flat()
        values.update({k.replace('__', '.'): v for k, v in flat.items()})
        return ExplorerConfig.from_flat(values)


def flat_fields() -> dict[str, type]:
    """Return ``{'section.field': type}`` of the schema, in declaration order."""
    out: dict[str, type] = {}
    defaults = ExplorerConfig.__new__(ExplorerConfig)
    for f in dataclasses.fields(ExplorerConfig):
        section = f.default_factory()  # type: ignore[misc]
        setattr(defaults, f.name, section)
        for g in dataclasses.fields(section):
            out[f'{f.name}.{g.name}'] = type(getattr(section, g.name))
    return out


def parameters_from_yaml(data: dict[str, Any], node_name: str | None = None) -> dict[str, Any]:
    """Pick the flat parameters out of a ROS parameter file's mapping (nested or dotted keys)."""
    if not isinstance(data, dict):
        msg = 'parameter file must hold a mapping'
        raise ConfigError(msg)
    params: dict[str, Any] = {}
    blocks = [v for v in data.values() if isinstance(v, dict) and 'ros__parameters' in v]
    if blocks:
        for key, block in data.items():
            if isinstance(block, dict) and 'ros__parameters' in block:
                if node_name is None or key in ('/**', node_name, f'/{node_name}'):
                    params.update(_flatten(block['ros__parameters']))
    else:
        params = _flatten(data)
    return params


def _flatten(tree: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(_flatten(value, f'{name}.'))
        else:
            out[name] = value
    return out


def _coerce(name: str, value: Any, kind: type) -> Any:
    """Convert ``value`` to the schema's type of ``name`` or raise ``ConfigError``."""
    if kind is bool:
        if isinstance(value, bool):
            return value
    elif kind is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif kind is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif kind is str:
        if isinstance(value, str):
            return value
    elif kind is list:
        if isinstance(value, list | tuple) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        ):
            return [float(v) for v in value]
    msg = f'parameter {name!r} must be of type {kind.__name__}, got {value!r}'
    raise ConfigError(msg)


def _require(ok: bool, name: str, value: Any, rule: str) -> None:
    if not ok:
        msg = f'parameter {name!r} = {value!r} is invalid: must be {rule}'
        raise ConfigError(msg)


def _positive(cfg: ExplorerConfig, *names: str) -> None:
    for name in names:
        section, field = name.split('.')
        value = getattr(getattr(cfg, section), field)
        _require(math.isfinite(value) and value > 0, name, value, '> 0 and finite')


def validate(cfg: ExplorerConfig) -> None:
    """Raise ``ConfigError`` naming the first invalid value; the one place for checks."""
    _positive(
        cfg,
        'robot.radius', 'robot.max_linear_speed', 'robot.max_angular_speed',
        'robot.max_linear_accel', 'robot.max_angular_accel', 'scan.max_range',
        'grid.resolution', 'grid.margin', 'grid.log_odds_occupied', 'grid.log_odds_max',
        'frontier.bin_width_deg', 'frontier.standoff', 'loop_closing.max_bhattacharyya',
        'loop_closing.correspondence_distance', 'loop_closing.max_candidate_distance',
        'loop_closing.max_translation_correction', 'loop_closing.max_rotation_correction',
        'loop_closing.max_tracking_translation', 'loop_closing.max_tracking_rotation',
        'known.entropy_limit', 'refine.max_pair_distance', 'refine.max_correction_m',
        'refine.max_correction_rad', 'refine.keyframe_radius', 'refine.keyframe_spacing',
        'explore.potential_scale',
        'sim.scanner_fov_deg', 'sim.scanner_max_range', 'sim.dt', 'sim.scan_rate',
        'node.sensor_timeout', 'node.collision_distance', 'node.goal_tolerance',
        'node.status_period',
    )
    r = cfg.robot
    _require(r.inflation_margin >= 0, 'robot.inflation_margin', r.inflation_margin, '>= 0')
    for name in ('scan.front_mount', 'scan.rear_mount'):
        mount = getattr(cfg.scan, name.split('.')[1])
        _require(
            len(mount) == 3 and all(math.isfinite(v) for v in mount),
            name, mount, 'three finite numbers [x m, y m, theta rad]',
        )
    g = cfg.grid
    _require(g.resolution <= 1.0, 'grid.resolution', g.resolution, '<= 1.0 m')
    _require(g.log_odds_free < 0, 'grid.log_odds_free', g.log_odds_free, '< 0')
    _require(g.log_odds_min < 0, 'grid.log_odds_min', g.log_odds_min, '< 0')
    _require(
        0 < g.free_probability < 0.5 < g.occupied_probability < 1,
        'grid.free_probability', (g.free_probability, g.occupied_probability),
        'with grid.occupied_probability: 0 < free < 0.5 < occupied < 1',
    )
    f = cfg.frontier
    _require(f.bin_width_deg <= 90, 'frontier.bin_width_deg', f.bin_width_deg, '<= 90')
    _require(f.min_group_cells >= 1, 'frontier.min_group_cells', f.min_group_cells, '>= 1')
    lc = cfg.loop_closing
    _require(
        0 < lc.min_matching_ratio <= 1,
        'loop_closing.min_matching_ratio', lc.min_matching_ratio, 'in (0, 1]',
    )
    _require(
        len(lc.voxel_pyramid) >= 1 and all(v > 0 for v in lc.voxel_pyramid),
        'loop_closing.voxel_pyramid', lc.voxel_pyramid, 'a non-empty list of sizes > 0 [m]',
    )
    _require(
        0 < lc.min_tracking_ratio <= 1,
        'loop_closing.min_tracking_ratio', lc.min_tracking_ratio, 'in (0, 1]',
    )
    _require(lc.max_candidates >= 1, 'loop_closing.max_candidates', lc.max_candidates, '>= 1')
    k = cfg.known
    _require(
        k.entropy_window >= 1 and k.entropy_window % 2 == 1,
        'known.entropy_window', k.entropy_window, 'an odd number of cells >= 1',
    )
    _require(k.min_view_gain >= 0, 'known.min_view_gain', k.min_view_gain, '>= 0 [m^2]')
    rf = cfg.refine
    _require(0 < rf.min_ratio <= 1, 'refine.min_ratio', rf.min_ratio, 'in (0, 1]')
    _require(0 < rf.min_consistency <= 1, 'refine.min_consistency', rf.min_consistency,
             'in (0, 1]')
    _require(rf.min_consistent_points >= 1, 'refine.min_consistent_points',
             rf.min_consistent_points, '>= 1')
    _require(rf.rounds >= 1, 'refine.rounds', rf.rounds, '>= 1')
    _require(rf.workers >= 0, 'refine.workers', rf.workers, '>= 0 (0: one per core)')
    _require(
        len(rf.voxel_pyramid) >= 1 and all(v > 0 for v in rf.voxel_pyramid),
        'refine.voxel_pyramid', rf.voxel_pyramid, 'a non-empty list of sizes > 0 [m]',
    )
    for name in ('keyframe_node_matches', 'keyframe_matches'):
        value = getattr(rf, name)
        _require(value >= 0, f'refine.{name}', value, '>= 0')
    for name in ('translation_per_m', 'rotation_per_m', 'rotation_per_rad'):
        value = getattr(cfg.odometry_noise, name)
        _require(value >= 0, f'odometry_noise.{name}', value, '>= 0')
    e = cfg.explore
    _require(e.strategy in STRATEGIES, 'explore.strategy', e.strategy, f'one of {STRATEGIES}')
    _require(e.bfs_fallback in BFS_FALLBACKS, 'explore.bfs_fallback', e.bfs_fallback,
             f'one of {BFS_FALLBACKS}')
    _require(e.max_steps >= 1, 'explore.max_steps', e.max_steps, '>= 1')
    _require(e.gain_scale >= 0, 'explore.gain_scale', e.gain_scale, '>= 0')
    _require(
        e.min_frontier_size >= 0, 'explore.min_frontier_size', e.min_frontier_size, '>= 0'
    )
    s = cfg.sim
    _require(s.scanner_fov_deg <= 360, 'sim.scanner_fov_deg', s.scanner_fov_deg, '<= 360')
    _require(s.scanner_beams >= 2, 'sim.scanner_beams', s.scanner_beams, '>= 2')
    _require(s.range_noise_std >= 0, 'sim.range_noise_std', s.range_noise_std, '>= 0')
    n = cfg.node
    _require(
        n.cmd_vel_type in CMD_VEL_TYPES, 'node.cmd_vel_type', n.cmd_vel_type,
        f'one of {CMD_VEL_TYPES}',
    )
    _require(bool(n.frame_id), 'node.frame_id', n.frame_id, 'a non-empty frame name')
