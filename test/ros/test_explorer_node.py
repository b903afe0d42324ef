"""The explorer node headless: parameter refusal, watchdog, Twist/TwistStamped, collision guard.

A stand-in explorer (same facade) returns a straight 5 m path, so the node's own behaviour is
tested: it drives, and zero velocity follows when a scan goes stale.
"""

import contextlib
import math
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import LaserScan

from frontier_tree_explorer.core.errors import ConfigError
from frontier_tree_explorer.core.explorer import Decision
from frontier_tree_explorer.core.grid import LocalGrid
from frontier_tree_explorer.core.scan import ScanData
from frontier_tree_explorer.core.tree import FrontierTree
from frontier_tree_explorer.ros import conversions as cv
from frontier_tree_explorer.ros.explorer_node import ExplorerNode, obstacle_on_path

MAX_SPIN_S = 15.0  # bound on waiting for an event (not a timing assertion)


class StandInExplorer:
    """The Explorer facade with a fixed answer: go ``goal_x`` (5 m) straight ahead."""

    def __init__(self, config, goal_x=5.0):
        self.config = config
        self.goal_x = goal_x
        self.tree = FrontierTree()
        self.tree.add_root()
        self.tree.add_child(0, [5.0, 0.0, 0.0], 5.0)
        self.steps = 0
        self.unreachable = 0
        self.observations = []
        self.keyframes = []

    def step(self, obs):
        self.steps += 1
        self.observations.append(obs)
        return Decision(
            complete=False, target_node=1, reason='stand-in',
            path=np.array([[0.0, 0.0], [self.goal_x, 0.0]]),
            goal_pose=np.array([self.goal_x, 0.0, 0.0]), path_length_m=self.goal_x, current_node=0,
            new_nodes=[1], loop_closure=None, decision_time_ms=0.1,
        )

    def report_unreachable(self):
        self.unreachable += 1

    def add_keyframe(self, obs):
        self.keyframes.append(obs)

    def finish_map(self):
        self.finished = getattr(self, 'finished', 0) + 1

    def close(self):
        self.closed = True

    def global_map(self):
        return LocalGrid(np.zeros((4, 4), dtype=np.float32), 0.5, np.array([-1.0, -1.0]))

    def map_to_odom(self):
        return np.zeros(3)

    def node_poses(self):
        return {0: np.zeros(3), 1: np.array([5.0, 0.0, 0.0])}

    def stats(self):
        return {'nodes': 2, 'active_nodes': 1, 'steps': self.steps,
                'keyframes': len(self.keyframes)}


def _scan_msg(stamp, ranges):
    scan = ScanData(-2.0, 4.0 / 99, 0.02, 5.6, np.asarray(ranges, dtype=float), stamp)
    return cv.laser_scan_message(scan, 'laser')


class Robot:
    """A stand-still robot: odometry at the origin, scans of open space (or a wall ahead)."""

    def __init__(self, ctx, cmd_type):
        self.node = Node('robot_stand_in', context=ctx)
        self.odom = self.node.create_publisher(Odometry, 'odom', 10)
        self.front = self.node.create_publisher(LaserScan, 'scan_front', 10)
        self.rear = self.node.create_publisher(LaserScan, 'scan_rear', 10)
        self.cmds = []
        self.node.create_subscription(cmd_type, 'cmd_vel', self.cmds.append, 50)
        self.publish_front = True
        self.publish_rear = True
        self.front_ranges = np.full(100, math.inf)
        self.pose = [0.0, 0.0, 0.0]
        self.goals = []
        self.node.create_subscription(PoseStamped, 'goal_pose', self.goals.append, 10)
        self.node.create_timer(0.02, self.tick)

    def tick(self):
        t = self.node.get_clock().now().nanoseconds * 1e-9
        self.odom.publish(cv.odometry_message(
            self.pose, 0.0, 0.0, frame_id='odom', child_frame_id='base_link', stamp=t
        ))
        if self.publish_front:
            self.front.publish(_scan_msg(t, self.front_ranges))
        if self.publish_rear:
            self.rear.publish(_scan_msg(t, np.full(100, math.inf)))


def _spin_until(ex, done, max_s=MAX_SPIN_S):
    end = time.monotonic() + max_s
    while not done() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.02)
    return done()


def _linear(msg):
    return (msg.twist if isinstance(msg, TwistStamped) else msg).linear.x


@pytest.fixture
def setup(ctx, request):
    cmd_type_name = getattr(request, 'param', 'twist')
    goals_only = cmd_type_name == 'goals_only'
    goal_x = 0.8 if cmd_type_name == 'near_goal' else 5.0
    cmd_type_name = 'twist_stamped' if cmd_type_name == 'twist_stamped' else 'twist'
    cmd_type = TwistStamped if cmd_type_name == 'twist_stamped' else Twist
    node = ExplorerNode(
        context=ctx,
        explorer_factory=lambda cfg: StandInExplorer(cfg, goal_x),
        parameter_overrides=[
            Parameter('node.cmd_vel_type', value=cmd_type_name),
            Parameter('node.goals_only', value=goals_only),
        ],
    )
    robot = Robot(ctx, cmd_type)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(robot.node)
    yield node, robot, ex, cmd_type
    ex.shutdown()
    robot.node.destroy_node()
    node.destroy_node()


def test_invalid_parameter_refused_at_start_naming_it(ctx):
    with pytest.raises(ConfigError, match=r'node\.cmd_vel_type'):
        ExplorerNode(
            context=ctx, explorer_factory=StandInExplorer,
            parameter_overrides=[Parameter('node.cmd_vel_type', value='twist_stampd')],
        )
    with pytest.raises(ConfigError, match=r'robot\.max_linear_speed'):
        ExplorerNode(
            context=ctx, explorer_factory=StandInExplorer,
            parameter_overrides=[Parameter('robot.max_linear_speed', value=0.0)],
        )


@pytest.mark.parametrize('setup', ['twist', 'twist_stamped'], indirect=True)
def test_drives_with_the_configured_command_type(setup):
    node, robot, ex, cmd_type = setup
    assert _spin_until(ex, lambda: any(_linear(m) > 0.0 for m in robot.cmds))
    assert node.state == 'moving'
    assert all(isinstance(m, cmd_type) for m in robot.cmds)
    assert len(node.explorer.observations) == 1
    obs = node.explorer.observations[0]
    assert obs.cloud.shape == (0, 2)  # open space: no hits,
    assert obs.free_endpoints.shape[0] == 200  # only max-range ends from both scanners
    if cmd_type is TwistStamped:
        assert robot.cmds[-1].header.frame_id == 'base_link'


@pytest.mark.parametrize('setup', ['goals_only'], indirect=True)
def test_goals_only_publishes_the_goal_and_waits_for_arrival(setup):
    node, robot, ex, _ = setup
    assert _spin_until(ex, lambda: node.state == 'waiting_goal' and robot.goals)
    goal = robot.goals[-1]
    assert (goal.pose.position.x, goal.header.frame_id) == (5.0, 'odom')
    assert all(_linear(m) == 0.0 for m in robot.cmds)  # it never drives itself
    robot.pose = [4.9, 0.05, 0.0]  # Nav2 (here: the test) brings the robot there
    assert _spin_until(ex, lambda: node.explorer.steps == 2)
    assert node.explorer.observations[1].odom_pose[:2] == pytest.approx([4.9, 0.05])


def test_watchdog_stale_scans_give_zero_velocity(setup):
    node, robot, ex, _ = setup
    assert _spin_until(ex, lambda: any(_linear(m) > 0.0 for m in robot.cmds))
    robot.publish_front = robot.publish_rear = False  # both scanners fall silent
    robot.cmds.clear()
    assert _spin_until(ex, lambda: len(robot.cmds) >= 3 and _linear(robot.cmds[-1]) == 0.0)
    # once stale, every command is zero while the scans stay silent
    n = len(robot.cmds)
    assert _spin_until(ex, lambda: len(robot.cmds) >= n + 5)
    assert all(_linear(m) == 0.0 for m in robot.cmds[n:])
    assert node.state == 'moving'  # it resumes when the scans come back
    robot.publish_front = robot.publish_rear = True
    robot.cmds.clear()
    assert _spin_until(ex, lambda: any(_linear(m) > 0.0 for m in robot.cmds))


def test_one_silent_scanner_goes_on_with_the_other(setup):
    node, robot, ex, _ = setup
    robot.publish_rear = False
    assert _spin_until(ex, lambda: any(_linear(m) > 0.0 for m in robot.cmds))
    assert node.explorer.observations[0].free_endpoints.shape[0] == 100  # front scan only


def test_pause_stops_the_robot(setup):
    node, robot, ex, _ = setup
    assert _spin_until(ex, lambda: any(_linear(m) > 0.0 for m in robot.cmds))
    response = node._srv_stop(None, type('R', (), {})())
    assert response.success
    robot.cmds.clear()
    assert _spin_until(ex, lambda: len(robot.cmds) >= 3)
    assert all(_linear(m) == 0.0 for m in robot.cmds) and node.state == 'paused'
    node._srv_start(None, type('R', (), {})())
    robot.cmds.clear()
    assert _spin_until(ex, lambda: any(_linear(m) > 0.0 for m in robot.cmds))


def _wall_ahead(robot):
    # the front scanner (at x = 0.13 m) sees a wall 0.3 m ahead: 0.43 m from the robot's centre
    angles = -2.0 + 4.0 / 99 * np.arange(100)
    robot.front_ranges = np.where(np.abs(angles) < 0.5, 0.3 / np.cos(angles), math.inf)


def test_collision_guard_stops_for_a_wall_ahead_and_reports_unreachable(setup):
    node, robot, ex, _ = setup
    assert _spin_until(ex, lambda: any(_linear(m) > 0.0 for m in robot.cmds))
    _wall_ahead(robot)
    assert _spin_until(ex, lambda: node.state == 'blocked')
    robot.cmds.clear()
    assert _spin_until(ex, lambda: len(robot.cmds) >= 3)
    assert all(_linear(m) == 0.0 for m in robot.cmds)
    # 5 m from the goal: after the retries the target is reported, then the explorer asked again
    assert _spin_until(ex, lambda: node.explorer.steps == 2)
    assert node.explorer.unreachable == 1


@pytest.mark.parametrize('setup', ['near_goal'], indirect=True)
def test_collision_guard_near_the_goal_observes_from_there(setup):
    node, robot, ex, _ = setup
    _wall_ahead(robot)  # the goal is 0.8 m ahead, the wall 0.43 m
    assert _spin_until(ex, lambda: node.explorer.steps == 2)
    assert node.explorer.unreachable == 0  # an arrival short of the goal, not a failure


def test_obstacle_on_path_geometry():
    # a straight path along x from the origin; the robot at the origin facing +x
    path = np.array([[0.0, 0.0], [5.0, 0.0]])
    pose = np.zeros(3)

    def hit(x, y, progress=0.0, length=0.42, half=0.2, at=pose, on=path):
        return obstacle_on_path(np.array([[x, y]]), np.asarray(at, float), on, progress,
                                length, half)

    # the corridor: the centre line from x = 0 to 0.42, 0.2 m on either side (so it reaches
    # 0.62 m ahead: a robot of radius 0.27 plus 0.35 m)
    assert hit(0.3, 0.0) and hit(0.3, 0.19) and hit(0.6, 0.0)
    assert not hit(0.3, 0.21)  # beside the corridor
    assert not hit(0.63, 0.0)  # beyond it
    assert not hit(-0.1, 0.0)  # behind the robot
    assert hit(1.5, 0.0, progress=1.2)  # the corridor starts where the robot is on the path
    assert not hit(0.5, 0.0, on=np.array([[0.0, 0.0], [0.2, 0.0]]))  # the path ends first
    # the path turns left by 90 degrees at x = 0.2: a point straight ahead is off the corridor
    bend = np.array([[0.0, 0.0], [0.2, 0.0], [0.2, 2.0]])
    assert not hit(0.45, 0.0, on=bend)  # 0.25 m from the corner (0.2, 0)
    assert hit(0.3, 0.2, on=bend)  # by the second leg, 0.4 m along the path
    # robot 0.1 m off the path: the connector to the path counts too
    assert hit(0.05, 0.05, at=[0.0, -0.1, math.pi / 2])  # ahead of a robot facing +y


def test_driving_keeps_a_scan_for_the_final_map_every_2_m(setup):
    node, robot, ex, _ = setup
    assert _spin_until(ex, lambda: node.state == 'moving')
    explorer = node.explorer
    assert explorer.keyframes == []
    robot.pose = [1.0, 0.0, 0.0]  # odometry as the robot drives along the 5 m path
    assert not _spin_until(ex, lambda: explorer.keyframes, max_s=1.0)
    robot.pose = [2.1, 0.0, 0.0]
    assert _spin_until(ex, lambda: explorer.keyframes)
    kept = explorer.keyframes[0]
    assert kept.odom_pose[0] == pytest.approx(2.1) and kept.cloud.shape[1] == 2
    robot.pose = [3.0, 0.0, 0.0]
    assert not _spin_until(ex, lambda: len(explorer.keyframes) > 1, max_s=1.0)
    assert node.status()['keyframes'] == 1


@contextlib.contextmanager
def _saving_node(ctx, explorer_factory, out):
    """The node with ``explorer_factory``, saving into ``out``, the stand-in robot, an executor."""
    node = ExplorerNode(
        context=ctx, explorer_factory=explorer_factory,
        parameter_overrides=[Parameter('node.output_dir', value=str(out))],
    )
    robot = Robot(ctx, Twist)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(robot.node)
    try:
        yield node, robot, ex
    finally:
        ex.shutdown()
        robot.node.destroy_node()
        node.destroy_node()


def test_stopped_mid_run_the_node_saves_the_map_so_far(ctx, tmp_path):
    import json

    out = tmp_path / 'run'
    with _saving_node(ctx, StandInExplorer, out) as (node, _, ex):
        assert _spin_until(ex, lambda: node.state == 'moving')
        node.shutdown_stop()  # what spin_node does on SIGINT / SIGTERM
        assert {'map.yaml', 'map.pgm', 'tree.json', 'map.png', 'status.json'} <= {
            p.name for p in out.iterdir()
        }
        status = json.loads((out / 'status.json').read_text())
        assert status['state'] == 'moving' and status['complete'] is False
        assert node.explorer.finished == 1  # refined before it was drawn
        assert node.explorer.closed  # its processes stopped after the save
        node.shutdown_stop()  # saved once
        assert node.explorer.finished == 1


def test_a_node_that_never_stepped_saves_nothing_on_exit(ctx, tmp_path):
    out = tmp_path / 'never'
    node = ExplorerNode(
        context=ctx, explorer_factory=StandInExplorer,
        parameter_overrides=[Parameter('node.output_dir', value=str(out))],
    )
    try:
        node.shutdown_stop()
        assert not out.exists()
    finally:
        node.destroy_node()


class StuckExplorer(StandInExplorer):
    """The facade of an explorer whose robot could not move: its first answer is 'stuck'."""

    def step(self, obs):
        if self.steps:
            return super().step(obs)
        self.steps += 1
        return Decision(
            complete=False, target_node=None, reason='stuck', path=np.zeros((0, 2)),
            goal_pose=None, path_length_m=0.0, current_node=0, new_nodes=[], loop_closure=None,
            decision_time_ms=0.1,
        )


def test_a_stuck_explorer_stops_the_robot_saves_the_map_and_start_resumes(ctx, tmp_path):
    import json

    from std_srvs.srv import Trigger

    out = tmp_path / 'stuck'
    with _saving_node(ctx, StuckExplorer, out) as (node, robot, ex):
        assert _spin_until(ex, lambda: node.state == 'stuck')
        status = json.loads((out / 'status.json').read_text())
        assert status['state'] == 'stuck' and status['complete'] is False
        assert status['reason'] == 'stuck'
        # it never drove: zero velocity only (repeated for ZERO_HOLD after the stop, then quiet)
        assert _spin_until(ex, lambda: robot.cmds)
        assert all(_linear(m) == 0.0 for m in robot.cmds)
        assert not _spin_until(ex, lambda: any(_linear(m) != 0.0 for m in robot.cmds), max_s=1.0)
        # freed, the robot is started again: it observes and drives to the next target
        response = node._srv_start(Trigger.Request(), Trigger.Response())
        assert response.success and 'resuming' in response.message
        assert _spin_until(ex, lambda: any(_linear(m) > 0.0 for m in robot.cmds))
        assert node.state == 'moving' and node.explorer.steps == 2
