"""Headless rclpy tests: an isolated DDS domain per test run, a private Context per test."""

import os
import warnings

# Set before any rclpy context is initialised: a domain of our own, discovery on loopback only.
os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 100)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import pytest  # noqa: E402

rclpy = pytest.importorskip('rclpy')

# rosidl_generator_py (imported lazily by rclpy on the first message type) pulls in lark, which
# imports the deprecated ``sre_parse``/``sre_constants``: import it once here with that one
# third-party warning ignored, so ``-W error`` still catches everything else.
with warnings.catch_warnings():
    warnings.filterwarnings('ignore', message=r"module 'sre_", category=DeprecationWarning)
    import rosidl_generator_py  # noqa: F401
    import rosidl_generator_py.generate_py_impl  # noqa: F401


@pytest.fixture
def ctx():
    """Yield an initialised private ``rclpy.Context`` and shut it down afterwards."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
