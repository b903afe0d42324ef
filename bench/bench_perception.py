"""Perception benchmark (issue 2, item 11): median times of the core's per-arrival operations.

    python bench/bench_perception.py [--map hall] [--repeat 30]

Inputs come from the simulator on the hall map (two 682-beam scanners, 8 m range, default
noise), at the map's spread start poses. Each figure is the median over ``--repeat`` (>= 30)
timed calls after two untimed warm-up calls, printed beside its target:

- cloud: ``merge_scans`` of a front + rear scan pair (odometry interpolated) [target 1 ms]
- grid update: ``LocalGrid.from_scan`` of that cloud on a 20 m x 20 m, 0.05 m local grid [5 ms]
- frontiers: ``find_frontier_groups`` (inflation, reach, frontier cells, the two-map rule
  against the same grid, polar-histogram segmentation) on that 20 m local map [20 ms]
- A*: ``astar`` on the inflated local map from the robot to the reachable cell farthest from
  it by path, across the map (inflation done once, outside the timing) [50 ms]
- search: the current cloud's direction histogram plus ``search_histograms`` against 1000
  stored histograms (of the map's clouds, each rotated by a random whole number of degrees)
  [2 ms]
- match: ``match_scans`` of two clouds 0.4 m and 15 deg apart, with an odometry-like initial
  guess (off by 0.1 m and 3 deg, as the explorer passes one) and the loop-closing parameters of
  the default configuration [20 ms]; the same without a guess is shown for information.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from frontier_tree_explorer.core import frontiers, planning  # noqa: E402
from frontier_tree_explorer.core import scan_matching as sm  # noqa: E402
from frontier_tree_explorer.core.config import ExplorerConfig  # noqa: E402
from frontier_tree_explorer.core.geometry import compose, relative  # noqa: E402
from frontier_tree_explorer.core.grid import LocalGrid  # noqa: E402
from frontier_tree_explorer.core.scan import PoseInterpolator, merge_scans  # noqa: E402
from frontier_tree_explorer.sim.maps import load_map, start_poses  # noqa: E402
from frontier_tree_explorer.sim.world import Simulator  # noqa: E402

LOCAL_GRID_HALF_SIZE = 10.0  # 20 m x 20 m local grid [m]
STORED_CLOUDS = 1000
WARMUP = 2

# name -> target [ms]
TARGETS_MS = {
    'cloud (merge_scans)': 1.0,
    'grid update (from_scan, 20 m)': 5.0,
    'frontiers + segmentation (20 m)': 20.0,
    'A* across the 20 m map': 50.0,
    'histogram search (1000 clouds)': 2.0,
    'match_scans (with guess)': 20.0,
    'match_scans (no guess)': None,
}


def median_ms(fn: Callable[[int], Any], repeat: int) -> float:
    """Return the median wall time [ms] of ``fn(i)`` over ``repeat`` calls after warm-up."""
    for i in range(WARMUP):
        fn(i)
    times = []
    for i in range(repeat):
        t0 = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _scan_pair(sim: Simulator) -> tuple[list[Any], PoseInterpolator]:
    """Return a front + rear scan 50 ms apart while the robot turns, and its odometry."""
    front = sim.scans(('front',))[0]
    t0, pose0 = sim.time, sim.odom_pose.copy()
    sim.step(0.0, 0.3)
    rear = sim.scans(('rear',))[0]
    odom = PoseInterpolator([t0, sim.time], [pose0, sim.odom_pose.copy()])
    return [front, rear], odom


def _cloud(sim: Simulator, config: ExplorerConfig) -> Any:
    scans, odom = _scan_pair(sim)
    mounts = [config.scan.front_mount, config.scan.rear_mount]
    return merge_scans(scans, mounts, odom, scans[0].stamp, max_range=config.scan.max_range)


def run(
    map_name: str = 'hall', repeat: int = 30, seed: int = 0
) -> tuple[dict[str, float], dict[str, Any]]:
    """Measure every figure; return ``({name: median [ms]}, facts about the inputs)``."""
    repeat = max(30, int(repeat))
    config = ExplorerConfig().replace(sim__seed=seed)
    gt = load_map(map_name)
    poses = start_poses(gt, 10, config.robot.radius)
    sims = [Simulator(gt, config, p) for p in poses]
    mounts = [config.scan.front_mount, config.scan.rear_mount]
    pairs = [_scan_pair(s) for s in sims]
    results: dict[str, float] = {}

    def cloud(i: int) -> Any:
        scans, odom = pairs[i % len(pairs)]
        return merge_scans(scans, mounts, odom, scans[0].stamp, max_range=config.scan.max_range)

    results['cloud (merge_scans)'] = median_ms(cloud, repeat)
    clouds = [cloud(i) for i in range(len(pairs))]

    def grid_update(i: int) -> LocalGrid:
        c = clouds[i % len(clouds)]
        return LocalGrid.from_scan(c.points, c.free_endpoints, config.grid, LOCAL_GRID_HALF_SIZE)

    results['grid update (from_scan, 20 m)'] = median_ms(grid_update, repeat)

    g = config.grid
    radius = config.robot.radius + config.robot.inflation_margin
    grids = [grid_update(i) for i in range(len(clouds))]
    states = [gr.states(g.free_probability, g.occupied_probability) for gr in grids]

    def frontier_step(i: int) -> Any:
        k = i % len(grids)
        return frontiers.find_frontier_groups(
            grids[k], np.zeros(2), radius=radius, merged_states=states[k], states=states[k],
            bin_width_deg=config.frontier.bin_width_deg,
            min_group_cells=config.frontier.min_group_cells, standoff=config.frontier.standoff,
        )

    results['frontiers + segmentation (20 m)'] = median_ms(frontier_step, repeat)

    queries = []
    for gr, st in zip(grids, states, strict=True):
        trav = planning.inflate(st, gr.resolution, radius)
        start = gr.world_to_cell(np.zeros((1, 2)))[0]
        field = planning.distance_field(trav, start)
        if not np.isfinite(field).any():
            continue
        goal = np.unravel_index(np.argmax(np.where(np.isfinite(field), field, -1.0)), field.shape)
        queries.append((trav, start, np.array(goal), gr.resolution, float(field[goal])))

    def astar(i: int) -> Any:
        trav, start, goal, res, _ = queries[i % len(queries)]
        return planning.astar(trav, start, goal, resolution=res)

    results['A* across the 20 m map'] = median_ms(astar, repeat)
    lengths = [q[4] * q[3] for q in queries]

    # 1000 stored histograms: the map's clouds, each at a random whole-degree heading
    rng = np.random.default_rng(seed)
    base = [sm.direction_histogram(c.points) for c in clouds]
    stored = np.stack([
        np.roll(base[k % len(base)], int(rng.integers(180))) for k in range(STORED_CLOUDS)
    ])

    def search(i: int) -> Any:
        h = sm.direction_histogram(clouds[i % len(clouds)].points)
        return sm.search_histograms(h, stored)

    results['histogram search (1000 clouds)'] = median_ms(search, repeat)

    # match pairs: the cloud at a start pose and one 0.4 m ahead, turned by 15 deg
    lc = config.loop_closing
    matches = []
    for k, p in enumerate(poses):
        moved = compose(p, [0.4, 0.0, math.radians(15.0)])
        if not _fits(gt, moved, config.robot.radius):
            continue
        sim_b = Simulator(gt, config.replace(sim__seed=seed + 100 + k), moved)
        truth = relative(p, moved)
        guess = compose(truth, [0.1, -0.05, math.radians(3.0)])
        matches.append((clouds[k].points, _cloud(sim_b, config).points, guess))

    def match(guess: bool) -> Callable[[int], Any]:
        def fn(i: int) -> Any:
            ref, cur, g0 = matches[i % len(matches)]
            return sm.match_scans(
                ref, cur, g0 if guess else None,
                correspondence_distance=lc.correspondence_distance,
                voxel_pyramid=lc.voxel_pyramid,
            )
        return fn

    if matches:
        results['match_scans (with guess)'] = median_ms(match(True), repeat)
        results['match_scans (no guess)'] = median_ms(match(False), repeat)
    info = {
        'map': gt.name,
        'repeat': repeat,
        'cloud_points_median': int(np.median([len(c.points) for c in clouds])),
        'grid_cells': grids[0].shape,
        'astar_length_m_median': float(np.median(lengths)) if lengths else math.nan,
        'match_pairs': len(matches),
    }
    return results, info


def _fits(gt: Any, pose: np.ndarray, radius: float) -> bool:
    cell = gt.world_to_cell(pose[None, :2])
    if not gt.inside(cell)[0]:
        return False
    r, c = (int(v) for v in cell[0])
    return bool(gt.clearance()[r, c] - 0.5 * gt.resolution > radius + 0.05)


def format_results(results: dict[str, float]) -> list[str]:
    """Return one line per figure: median, target and PASS / OVER."""
    lines = [f'{"perception (median)":<34} {"time":>10} {"target":>10}  verdict']
    for name, target in TARGETS_MS.items():
        if name not in results:
            lines.append(f'{name:<34} {"n/a":>10}')
            continue
        value = results[name]
        if target is None:
            lines.append(f'{name:<34} {value:>7.2f} ms {"-":>10}  (info)')
            continue
        verdict = 'PASS' if value <= target else 'OVER'
        lines.append(f'{name:<34} {value:>7.2f} ms {target:>7.1f} ms  {verdict}')
    return lines


def main(argv: list[str] | None = None) -> int:
    """Print the perception figures beside their targets."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--map', default='hall')
    parser.add_argument('--repeat', type=int, default=30, help='timed calls per figure (>= 30)')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    results, info = run(args.map, args.repeat, args.seed)
    print(
        f"perception benchmark on {info['map']}: {info['repeat']} timed calls each, "
        f"clouds of ~{info['cloud_points_median']} points, local grid {info['grid_cells']} "
        f"cells, A* paths ~{info['astar_length_m_median']:.1f} m, "
        f"{info['match_pairs']} match pairs"
    )
    print('\n'.join(format_results(results)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
