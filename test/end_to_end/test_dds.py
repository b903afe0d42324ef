"""End to end over DDS: the fake robot and the explorer as two processes explore small_room.

Runs ``frontier-tree-demo`` (``python -m frontier_tree_explorer.tools.demo``) in a subprocess: it
starts both nodes on a private ROS_DOMAIN_ID with LOCALHOST discovery and simulated time at a
real-time factor of 3, waits for the status to say complete, calls save_map and scores the saved
map against the ground truth. The demo's own wall-clock limit (280 s) keeps the run within the
five minutes allowed; a timeout makes it exit non-zero.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DEMO_TIMEOUT_S = 280  # the demo gives up (exit 1) after this much wall time
MIN_COVERAGE = 0.99  # the headless simulator gives 0.999 here (tools.demo.on_lattice)

pytest.importorskip('rclpy')


@pytest.mark.slow
def test_fake_robot_and_explorer_explore_small_room_over_dds(tmp_path):
    out = tmp_path / 'demo'
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + (
        [env['PYTHONPATH']] if env.get('PYTHONPATH') else []
    ))
    proc = subprocess.run(
        [sys.executable, '-m', 'frontier_tree_explorer.tools.demo', '--map', 'small_room',
         '--out', str(out), '--timeout', str(DEMO_TIMEOUT_S), '--real-time-factor', '3'],
        env=env, capture_output=True, text=True, timeout=DEMO_TIMEOUT_S + 60, check=False,
    )
    summary_path = out / 'summary.json'
    assert summary_path.exists(), proc.stdout + proc.stderr
    summary = json.loads(summary_path.read_text())
    logs = '\n'.join((out / f).read_text()[-3000:] for f in ('explorer.log', 'fake_robot.log')
                     if (out / f).exists())
    assert proc.returncode == 0, f'{proc.stdout}\n{proc.stderr}\n{logs}'
    assert summary['complete'] and summary['status']['complete']
    assert summary['status']['state'] == 'complete'
    assert summary['map_saved']
    for name in ('map.pgm', 'map.yaml', 'tree.json', 'map.png'):
        assert (out / name).stat().st_size > 0, name
    tree = json.loads((out / 'tree.json').read_text())
    assert len(tree['nodes']) == summary['status']['nodes'] >= 2
    assert summary['coverage'] >= MIN_COVERAGE, summary
    # both nodes were stopped cleanly by SIGINT
    assert summary['explorer_exit_code'] == 0 and summary['fake_robot_exit_code'] == 0
    assert 'small_room: complete' in proc.stdout
