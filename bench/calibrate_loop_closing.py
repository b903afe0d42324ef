"""Calibrate loop closing (DESIGN.md §5): recall and false acceptance of the matching ratio.

Run: ``.venv/bin/python bench/calibrate_loop_closing.py [--pairs 60] [--max-range 8]``.

Data sets:
- the FR079 and ACES CARMEN logs in ``../shared/data/laser/`` (180 deg scanners, GMapping-corrected
  poses taken as ground truth), ranges capped at ``--max-range`` (8 m, the robot's setting);
- simulated 360 deg clouds (two 240 deg scanners, front and rear, 682 beams, 8 m, 1 cm noise) ray
  cast in a synthetic 30 x 16 m office floor (corridor, rooms with doors, furniture).

Pairs: true revisits (scans within 1.5 m and 45 deg of each other, more than 30 s apart; for
the simulated 360 deg clouds any heading) and unrelated places (more than 10 m apart). Each pair
is matched without an initial guess, as an accidental loop closing is. A revisit counts as
recalled at a threshold when its ratio exceeds the threshold *and* the transform is right (within
0.15 m and 2 deg of the reference); an accepted revisit with a wrong transform is reported apart
(it would be a false loop). The ratio for every correspondence distance is computed on the
transform found with ``--match-distance``. Also printed: consecutive-pair accuracy, match time and
the histogram search time over 1000 stored clouds.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from frontier_tree_explorer.core.geometry import (  # noqa: E402
    relative,
    transform_points,
    wrap_angle,
)
from frontier_tree_explorer.core.scan_matching import (  # noqa: E402
    direction_histogram,
    match_scans,
    matching_ratio,
    search_histograms,
)
from frontier_tree_explorer.tools.carmen import read_carmen  # noqa: E402

LASER = REPO.parent / 'shared' / 'data' / 'laser'
LOGS = {
    'fr079': LASER / 'fr079' / 'freiburg-079-corrected.log.gz',
    'aces': LASER / 'aces' / 'aces-corrected.log.gz',
}
DISTANCES = (0.05, 0.1, 0.15, 0.2, 0.3)
THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.75, 0.8, 0.85, 0.9)
GOOD_TRANSLATION = 0.15  # [m]
GOOD_ROTATION = math.radians(2.0)


# ------------------------------------------------------------------------------------------
# Synthetic 360 deg office floor


def office_floor() -> tuple[np.ndarray, list[tuple[float, float, float, float]]]:
    """Return wall segments (S, 4) [x1 y1 x2 y2] and free rectangles (x0, y0, x1, y1) [m].

    A 30 x 16 m floor: a corridor (7 <= y <= 9) between two rows of rooms of random widths
    (4 to 7 m) and depths, 1 m doors at random places, 1 to 3 boxes of furniture per room.
    Rooms still look alike (that is what offices do): unrelated places can match.
    """
    segs: list[list[float]] = []
    rng = np.random.default_rng(7)

    def wall(x1: float, y1: float, x2: float, y2: float) -> None:
        segs.append([x1, y1, x2, y2])

    def box(x0: float, y0: float, x1: float, y1: float) -> None:
        wall(x0, y0, x1, y0)
        wall(x1, y0, x1, y1)
        wall(x1, y1, x0, y1)
        wall(x0, y1, x0, y0)

    box(0, 0, 30, 16)
    free = [(0.5, 7.5, 29.5, 8.5)]
    for y_wall, y_far in ((7.0, 0.0), (9.0, 16.0)):
        x0 = 0.0
        while x0 < 29.0:
            x1 = min(30.0, x0 + rng.uniform(4.0, 7.0))
            if 30.0 - x1 < 3.0:
                x1 = 30.0
            depth = rng.uniform(4.5, 7.0)
            back = y_wall - depth if y_far < y_wall else y_wall + depth
            door = rng.uniform(x0 + 0.3, x1 - 1.3)
            wall(x0, y_wall, door, y_wall)
            wall(door + 1.0, y_wall, x1, y_wall)
            if x1 < 30.0:
                wall(x1, y_wall, x1, y_far)
            wall(x0, back, x1, back)
            lo, hi = sorted((y_wall, back))
            free.append((x0 + 0.6, lo + 0.6, x1 - 0.6, hi - 0.6))
            for _ in range(rng.integers(1, 4)):
                w, h = rng.uniform(0.4, 1.6), rng.uniform(0.4, 1.2)
                cx = rng.uniform(x0 + 0.2, x1 - 0.2 - w)
                cy = rng.uniform(lo + 0.2, hi - 0.2 - h)
                box(cx, cy, cx + w, cy + h)
            x0 = x1
    for x in (5.0, 12.5, 21.0):  # pillars in the corridor
        box(x, 7.8, x + 0.3, 8.1)
    return np.array(segs, dtype=float), free


def raycast(segs: np.ndarray, origin: np.ndarray, bearings: np.ndarray, max_range: float):
    """Return ranges [m] of rays from ``origin`` (2,) at world ``bearings`` (B,) (inf: none)."""
    d = np.stack([np.cos(bearings), np.sin(bearings)], axis=1)
    p1, e = segs[:, :2], segs[:, 2:] - segs[:, :2]
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    w = p1[None] - origin
    with np.errstate(divide='ignore', invalid='ignore'):
        r = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    ok = (np.abs(den) > 1e-12) & (r > 1e-6) & (u >= 0) & (u <= 1)
    r = np.where(ok, r, np.inf).min(axis=1)
    return np.where(r < max_range, r, np.inf)


def sim_cloud(segs: np.ndarray, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Merged cloud [m] in the robot frame of two 240 deg scanners (front, rear)."""
    out = []
    for mount in ((0.13, 0.0, 0.0), (-0.13, 0.0, math.pi)):
        beams = np.linspace(-math.radians(120), math.radians(120), 682)
        world = transform_points(pose, np.array(mount[:2])[None, :])[0]
        r = raycast(segs, world, beams + pose[2] + mount[2], 8.0)
        r = r + rng.normal(0.0, 0.01, r.shape)
        keep = np.isfinite(r)
        local = np.column_stack([r[keep] * np.cos(beams[keep]), r[keep] * np.sin(beams[keep])])
        out.append(transform_points(mount, local))
    return np.vstack(out)


def in_sight(segs: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Return True when no wall cuts the segment between the positions of poses a and b."""
    gap = float(np.hypot(*(b[:2] - a[:2])))
    bearing = np.array([math.atan2(b[1] - a[1], b[0] - a[0])])
    return bool(raycast(segs, a[:2], bearing, 100.0)[0] > gap)


def sim_places(count: int, rng: np.random.Generator):
    segs, free = office_floor()
    poses = []
    for _ in range(count):
        x0, y0, x1, y1 = free[rng.integers(len(free))]
        heading = rng.uniform(-math.pi, math.pi)
        poses.append(np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), heading]))
    return segs, poses


# ------------------------------------------------------------------------------------------


def evaluate(pairs, clouds, poses, args, translation_search=True):
    """Match each pair; return rows (ratios at DISTANCES, correct, time [s])."""
    rows = []
    for i, j in pairs:
        ref, cur = clouds[i], clouds[j]
        truth = relative(poses[i], poses[j])
        t0 = time.perf_counter()
        res = match_scans(
            ref, cur, correspondence_distance=args.match_distance,
            translation_search=translation_search, translation_window=args.window,
        )
        dt = time.perf_counter() - t0
        moved = transform_points(res.transform, cur)
        ratios = [matching_ratio(ref, moved, d) for d in DISTANCES]
        err_t = float(np.hypot(*(res.transform[:2] - truth[:2])))
        err_r = abs(float(wrap_angle(res.transform[2] - truth[2])))
        correct = err_t < GOOD_TRANSLATION and err_r < GOOD_ROTATION
        rows.append((ratios, correct, dt))
    return rows


def pick_pairs(poses, stamps, rng, count, revisit: bool, any_heading: bool):
    xy = np.array([p[:2] for p in poses])
    th = np.array([p[2] for p in poses])
    n = len(poses)
    dist = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    dth = np.abs(wrap_angle(th[:, None] - th[None, :]))
    dt = np.abs(stamps[:, None] - stamps[None, :])
    upper = np.triu(np.ones((n, n), dtype=bool), 1)
    if revisit:
        ok = upper & (dist < 1.5) & (dt > 30.0)
        if not any_heading:
            ok &= dth < math.radians(45.0)
    else:
        ok = upper & (dist > 10.0)
    ii, jj = np.nonzero(ok)
    if len(ii) == 0:
        return []
    sel = rng.choice(len(ii), size=min(count, len(ii)), replace=False)
    return list(zip(ii[sel].tolist(), jj[sel].tolist(), strict=True))


def table(name, rev_rows, unrel_rows):
    print(f'\n== {name}: {len(rev_rows)} revisits, {len(unrel_rows)} unrelated pairs')
    correct = np.array([c for _, c, _ in rev_rows])
    ms = 1e3 * np.median([t for *_, t in rev_rows + unrel_rows])
    print(f'   transform right (<{GOOD_TRANSLATION} m, <2 deg) on {correct.mean():.2f} of'
          f' revisits; median match time {ms:.1f} ms')
    rev = np.array([r for r, _, _ in rev_rows])
    unr = np.array([r for r, _, _ in unrel_rows])
    for k, d in enumerate(DISTANCES):
        print(f'   d = {d:.2f} m: ratio median revisit {np.median(rev[:, k]):.2f}'
              f' (right ones {np.median(rev[correct, k]) if correct.any() else np.nan:.2f}),'
              f' unrelated median {np.median(unr[:, k]):.2f} max {unr[:, k].max():.2f}')
        cells = []
        for tau in THRESHOLDS:
            acc = rev[:, k] > tau
            recall = np.mean(acc & correct)
            wrong = np.mean(acc & ~correct)
            fa = np.mean(unr[:, k] > tau)
            cells.append(f'{tau:.2f}:{recall:.2f}/{wrong:.2f}/{fa:.2f}')
        print('     tau:recall/wrong-accepted/false-acceptance  ' + '  '.join(cells))


def consecutive(name, lasers, gap, args):
    idx = np.linspace(0, len(lasers) - gap - 1, 50).astype(int)
    errs = []
    for i in idx:
        a, b = lasers[i], lasers[i + gap]
        truth = relative(a.laser_pose, b.laser_pose)
        res = match_scans(a.points(args.max_range), b.points(args.max_range))
        errs.append([np.hypot(*(res.transform[:2] - truth[:2])),
                     abs(math.degrees(wrap_angle(res.transform[2] - truth[2])))])
    e = np.array(errs)
    print(f'   consecutive pairs ({name}, {gap} apart, no guess): median error '
          f'{np.median(e[:, 0]) * 100:.1f} cm, {np.median(e[:, 1]):.2f} deg;'
          f' p90 {np.percentile(e[:, 0], 90) * 100:.1f} cm, {np.percentile(e[:, 1], 90):.2f} deg')


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--pairs', type=int, default=60, help='pairs of each kind per data set')
    ap.add_argument('--max-range', type=float, default=8.0, help='real logs: range cap [m]')
    ap.add_argument('--match-distance', type=float, default=0.1, help='[m]')
    ap.add_argument('--window', type=float, default=1.5, help='translation search +- [m]')
    ap.add_argument('--no-search-too', action='store_true',
                    help='also run without the translation search (to measure its effect)')
    ap.add_argument('--skip-real', action='store_true')
    ap.add_argument('--skip-sim', action='store_true')
    args = ap.parse_args()
    rng = np.random.default_rng(0)

    hists = rng.random((1000, 180))
    hists /= hists.sum(axis=1, keepdims=True)
    times = []
    for _ in range(50):
        t0 = time.perf_counter()
        search_histograms(hists[0], hists)
        times.append(time.perf_counter() - t0)
    print(f'histogram search over 1000 stored: median {1e3 * np.median(times):.2f} ms')

    if not args.skip_real:
        for name, path in LOGS.items():
            if not path.exists():
                print(f'{path} missing: skipped')
                continue
            lasers = read_carmen(path).lasers
            consecutive(name, lasers, 5 if name == 'fr079' else 1, args)
            clouds = [r.points(args.max_range) for r in lasers]
            poses = [r.laser_pose for r in lasers]
            stamps = np.array([r.timestamp for r in lasers])
            keep = [k for k, c in enumerate(clouds) if len(c) >= 30]
            sub = keep[:: max(1, len(keep) // 800)]  # thin long logs for the pair search
            rev = pick_pairs([poses[k] for k in sub], stamps[sub], rng, args.pairs, True, False)
            unr = pick_pairs([poses[k] for k in sub], stamps[sub], rng, args.pairs, False, False)
            rev = [(sub[i], sub[j]) for i, j in rev]
            unr = [(sub[i], sub[j]) for i, j in unr]
            for search in ([True, False] if args.no_search_too else [True]):
                tag = f'{name} 180 deg, {args.max_range:g} m' + ('' if search else ', no search')
                table(tag, evaluate(rev, clouds, poses, args, search),
                      evaluate(unr, clouds, poses, args, search))

    if not args.skip_sim:
        segs, poses = sim_places(600, rng)
        stamps = np.arange(len(poses)) * 60.0  # every place a minute apart
        rev = [
            (i, j) for i, j in pick_pairs(poses, stamps, rng, 3 * args.pairs, True, True)
            if in_sight(segs, poses[i], poses[j])
        ][: args.pairs]
        unr = pick_pairs(poses, stamps, rng, args.pairs, False, True)
        needed = sorted({k for pair in rev + unr for k in pair})
        clouds = {k: sim_cloud(segs, poses[k], rng) for k in needed}
        for search in ([True, False] if args.no_search_too else [True]):
            tag = 'simulated 360 deg, 8 m' + ('' if search else ', no search')
            table(tag, evaluate(rev, clouds, poses, args, search),
                  evaluate(unr, clouds, poses, args, search))
        sizes = [len(c) for c in clouds.values()]
        print(f'   simulated cloud sizes: median {np.median(sizes):.0f} points')
        print(f'   direction histogram of one: {direction_histogram(clouds[needed[0]]).max():.3f}'
              ' peak mass')


if __name__ == '__main__':
    main()
