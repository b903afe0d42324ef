"""ROS parameters in the core's schema: one parameter per dotted name of ``ExplorerConfig``.

``declare_config(node)`` declares ``grid.resolution``, ``node.cmd_vel_type``, ... with the core's
defaults (lists as double arrays), reads them back once and returns a validated
``ExplorerConfig``; a bad value raises ``ConfigError`` naming it (and logs it), so a node refuses
to start rather than fail later. ``add_validation_callback(node, ...)`` refuses invalid runtime
changes (``ros2 param set``) with a ``SetParametersResult`` whose reason names the value.
"""

from __future__ import annotations

import array
from collections.abc import Callable, Iterable
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from frontier_tree_explorer.core.config import ExplorerConfig, flat_fields
from frontier_tree_explorer.core.errors import ConfigError


def _plain(value: Any) -> Any:
    """Turn rclpy's array values (``array.array``, tuples) into plain lists."""
    if isinstance(value, array.array | tuple):
        return list(value)
    return value


def schema_names(
    sections: Iterable[str] | None = None, extra_names: Iterable[str] = ()
) -> list[str]:
    """Return the schema's dotted names: all, or those of ``sections`` and ``extra_names``."""
    names = list(flat_fields())
    if sections is None:
        return names
    wanted = set(sections)
    extra = set(extra_names)
    return [n for n in names if n.split('.', 1)[0] in wanted or n in extra]


def declare_config(
    node: Node, sections: Iterable[str] | None = None, extra_names: Iterable[str] = ()
) -> ExplorerConfig:
    """Declare one parameter per dotted name (core default) and return the validated config.

    Only the names of ``sections`` (and ``extra_names``) are declared when ``sections`` is given;
    the others keep the core's defaults in the returned config.

    Parameters are declared with ``dynamic_typing`` so that ``grid.resolution: 1`` (an integer in a
    YAML file) is accepted as 1.0; the core's ``from_flat`` coerces and checks every type and
    range. Raises ``ConfigError`` (after logging it) naming the first bad value.
    """
    defaults = ExplorerConfig().to_flat()
    names = schema_names(sections, extra_names)
    values: dict[str, Any] = {}
    for name in names:
        descriptor = ParameterDescriptor(dynamic_typing=True, description=f'core config {name}')
        param = node.declare_parameter(name, defaults[name], descriptor)
        values[name] = _plain(param.value)
    try:
        return ExplorerConfig.from_flat(values)
    except ConfigError as exc:
        node.get_logger().error(f'refusing to start: {exc}')
        raise


def config_with_changes(config: ExplorerConfig, params: Iterable[Parameter]) -> ExplorerConfig:
    """Return ``config`` with the schema parameters in ``params`` changed (ConfigError if bad)."""
    fields = flat_fields()
    changes = {p.name: _plain(p.value) for p in params if p.name in fields}
    if not changes:
        return config
    values = config.to_flat()
    values.update(changes)
    return ExplorerConfig.from_flat(values)


def add_validation_callback(
    node: Node,
    get_config: Callable[[], ExplorerConfig],
    on_change: Callable[[ExplorerConfig], None] | None = None,
) -> None:
    """Refuse runtime parameter changes that make the config invalid; pass valid ones on.

    ``get_config()`` gives the node's current config; ``on_change(new)`` (if given) receives the
    accepted config. A refusal's reason is the ``ConfigError`` message, which names the value.
    """

    def callback(params: list[Parameter]) -> SetParametersResult:
        try:
            new = config_with_changes(get_config(), params)
        except ConfigError as exc:
            node.get_logger().warning(f'parameter change refused: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        if on_change is not None:
            on_change(new)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)
