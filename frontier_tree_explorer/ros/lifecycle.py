"""Running a node the Jazzy way: init, spin until interrupted, stop cleanly, shut down."""

from __future__ import annotations

import signal
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


class _Interrupt:
    """Raises KeyboardInterrupt on SIGINT / SIGTERM and remembers that it did."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum, frame) -> None:
        self.signum = signum
        raise KeyboardInterrupt


def spin_node(
    make_node: Callable[[], Node],
    *,
    refused: tuple[type[BaseException], ...],
    on_stop: Callable[[Node], None] | None = None,
    args: list[str] | None = None,
) -> int:
    """Spin the node ``make_node()`` until SIGINT or SIGTERM; return the exit code.

    Our own signal handling: rclpy's handler would shut the context down before ``on_stop``
    (e.g. a last zero-velocity command) could publish. An exception of ``refused`` (a refused
    parameter, already logged by the node with its name) gives exit code 2.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    interrupt = _Interrupt()
    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    node = None
    code = 0
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except refused:
        code = 2
    except RuntimeError:
        # An interrupt that arrives inside a pybind11 call (rclpy's take of a message) comes
        # out as "RuntimeError: Unable to convert call argument"; it is still the interrupt.
        if interrupt.signum is None:
            raise
    finally:
        if node is not None:
            if on_stop is not None:
                on_stop(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return code
