"""The node parameters mirror the core schema; bad values are refused at start and at run time."""

import math
from pathlib import Path

import pytest
import rclpy
import yaml
from rclpy.node import Node
from rclpy.parameter import Parameter

from frontier_tree_explorer.core.config import ExplorerConfig, flat_fields, parameters_from_yaml
from frontier_tree_explorer.core.errors import ConfigError
from frontier_tree_explorer.ros.explorer_node import ExplorerNode
from frontier_tree_explorer.ros.params import (
    add_validation_callback,
    config_with_changes,
    declare_config,
    schema_names,
)


def _node(ctx, overrides=()):
    return Node('params_test', context=ctx, parameter_overrides=list(overrides))


def test_every_schema_name_is_declared_with_the_core_default(ctx):
    node = _node(ctx)
    try:
        cfg = declare_config(node)
        assert cfg == ExplorerConfig()
        defaults = ExplorerConfig().to_flat()
        for name in defaults:
            assert node.has_parameter(name), name
        assert list(node.get_parameter('scan.rear_mount').value) == pytest.approx(
            [-0.13, 0.0, math.pi]
        )
        assert node.get_parameter('node.cmd_vel_type').value == 'twist'
    finally:
        node.destroy_node()


def test_overrides_are_read_into_the_config_int_accepted_for_float(ctx):
    node = _node(
        ctx,
        [
            Parameter('grid.resolution', value=1),  # an int where a float is expected
            Parameter('scan.front_mount', value=[0.2, 0.05, 0.1]),
            Parameter('node.cmd_vel_type', value='twist_stamped'),
            Parameter('explore.strategy', value='dfs'),
        ],
    )
    try:
        cfg = declare_config(node)
        assert cfg.grid.resolution == 1.0 and isinstance(cfg.grid.resolution, float)
        assert cfg.scan.front_mount == pytest.approx([0.2, 0.05, 0.1])
        assert cfg.node.cmd_vel_type == 'twist_stamped'
        assert cfg.explore.strategy == 'dfs'
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    ('name', 'value'),
    [
        ('grid.resolution', -0.05),
        ('node.cmd_vel_type', 'twist_stampd'),
        ('scan.front_mount', [0.1, 0.0]),
        ('node.sensor_timeout', 'half a second'),
        ('known.entropy_window', 6),
        ('known.min_view_gain', -1.0),
        ('refine.min_consistency', 1.5),
        ('refine.min_consistent_points', 0),
        ('refine.keyframe_matches', -1),
        ('refine.keyframe_radius', 0.0),
        ('refine.keyframe_spacing', 0.0),
        ('refine.rounds', 0),
        ('refine.workers', -1),
        ('refine.voxel_pyramid', [0.25, -0.1]),
    ],
)
def test_invalid_value_is_refused_at_start_naming_it(ctx, name, value):
    node = _node(ctx, [Parameter(name, value=value)])
    try:
        with pytest.raises(ConfigError, match=name.replace('.', r'\.')):
            declare_config(node)
    finally:
        node.destroy_node()


def test_sections_limit_the_declared_names(ctx):
    node = _node(ctx)
    try:
        declare_config(node, sections=['sim', 'robot'])
        assert node.has_parameter('sim.seed') and node.has_parameter('robot.radius')
        assert not node.has_parameter('grid.resolution')
        assert all(n.split('.')[0] in ('sim', 'robot') for n in schema_names(['sim', 'robot']))
    finally:
        node.destroy_node()


def test_runtime_change_refused_when_invalid_accepted_when_valid(ctx):
    node = _node(ctx)
    try:
        state = {'cfg': declare_config(node)}
        accepted = []

        def on_change(cfg):
            state['cfg'] = cfg
            accepted.append(cfg)

        add_validation_callback(node, lambda: state['cfg'], on_change)
        (bad,) = node.set_parameters([Parameter('node.goal_tolerance', value=-1.0)])
        assert not bad.successful
        assert 'node.goal_tolerance' in bad.reason
        assert node.get_parameter('node.goal_tolerance').value == pytest.approx(0.15)
        assert not accepted

        (good,) = node.set_parameters([Parameter('node.goal_tolerance', value=0.3)])
        assert good.successful
        assert state['cfg'].node.goal_tolerance == pytest.approx(0.3)
        assert node.get_parameter('node.goal_tolerance').value == pytest.approx(0.3)
    finally:
        node.destroy_node()


def test_config_with_changes_ignores_names_outside_the_schema():
    cfg = ExplorerConfig()
    same = config_with_changes(cfg, [Parameter('use_sim_time', value=True)])
    assert same is cfg
    changed = config_with_changes(cfg, [Parameter('grid.margin', value=2.0)])
    assert changed.grid.margin == 2.0
    with pytest.raises(ConfigError, match=r'grid\.margin'):
        config_with_changes(cfg, [Parameter('grid.margin', value=0.0)])


CONFIG_DIR = Path(__file__).resolve().parents[2] / 'config'


def test_default_yaml_lists_every_explorer_parameter_with_the_core_default():
    data = yaml.safe_load((CONFIG_DIR / 'default.yaml').read_text())
    listed = parameters_from_yaml(data, 'explorer')
    expected = {k: v for k, v in ExplorerConfig().to_flat().items() if not k.startswith('sim.')}
    assert sorted(listed) == sorted(expected)
    for name, value in expected.items():
        assert listed[name] == pytest.approx(value) if isinstance(value, float | list) else (
            listed[name] == value
        ), name


@pytest.mark.parametrize('name', ['default.yaml', 'p3dx.yaml', 'sim.yaml', 'short_travel.yaml'])
def test_config_files_are_valid_for_the_nodes_that_read_them(ctx, name):
    path = str(CONFIG_DIR / name)
    data = yaml.safe_load(Path(path).read_text())
    for node_name in ('explorer', 'fake_robot'):
        if node_name in data:
            flat = parameters_from_yaml(data, node_name)
            schema = {k: v for k, v in flat.items() if k in flat_fields()}
            ExplorerConfig.from_flat(schema)  # raises ConfigError naming a bad value


def test_short_travel_yaml_overlays_the_robots_file():
    """Two ``--params-file``, as README says: the robot's values and the overlay's both hold."""
    context = rclpy.Context()
    rclpy.init(context=context, args=[
        'explorer', '--ros-args', '--params-file', str(CONFIG_DIR / 'p3dx.yaml'),
        '--params-file', str(CONFIG_DIR / 'short_travel.yaml'),
    ])
    try:
        node = ExplorerNode(context=context)
        try:
            assert node.config.known.min_view_gain == pytest.approx(1.0)  # the overlay
            assert node.config.scan.max_range == pytest.approx(5.6)  # the robot's file
            assert node.config.known.entropy_limit == ExplorerConfig().known.entropy_limit
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_p3dx_yaml_is_the_two_urg_04lx_robot():
    cfg = ExplorerConfig.from_flat({
        k: v
        for k, v in parameters_from_yaml(
            yaml.safe_load((CONFIG_DIR / 'p3dx.yaml').read_text()), 'explorer'
        ).items()
    })
    assert cfg.scan.max_range == pytest.approx(5.6)
    assert cfg.scan.rear_mount[2] == pytest.approx(math.pi)
    assert cfg.scan.front_mount[0] > 0 > cfg.scan.rear_mount[0]
    assert cfg.node.cmd_vel_type == 'twist_stamped'
