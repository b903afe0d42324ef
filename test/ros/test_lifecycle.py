"""spin_node: an interrupt is a clean stop, even when it surfaces inside a pybind11 call."""

from __future__ import annotations

import signal

import pytest
import rclpy
from rclpy.node import Node

from frontier_tree_explorer.ros import lifecycle


def _interrupt_inside_pybind(_node) -> None:
    """What rclpy's take does when SIGINT arrives mid-call: RuntimeError from the interrupt."""
    try:
        signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
    except KeyboardInterrupt as exc:
        raise RuntimeError('Unable to convert call argument') from exc


def _plain_runtime_error(_node) -> None:
    raise RuntimeError('a real fault')


def test_an_interrupt_seen_as_runtime_error_stops_cleanly(monkeypatch) -> None:
    stopped = []
    previous = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(rclpy, 'spin', _interrupt_inside_pybind)
    try:
        code = lifecycle.spin_node(
            lambda: Node('lifecycle_test'), refused=(), on_stop=stopped.append
        )
    finally:
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])
    assert code == 0 and len(stopped) == 1


def test_a_runtime_error_without_an_interrupt_is_not_swallowed(monkeypatch) -> None:
    previous = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(rclpy, 'spin', _plain_runtime_error)
    try:
        with pytest.raises(RuntimeError, match='a real fault'):
            lifecycle.spin_node(lambda: Node('lifecycle_test'), refused=())
    finally:
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])
