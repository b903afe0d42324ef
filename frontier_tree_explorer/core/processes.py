"""Other processes for work that holds Python's lock: how they start, and how many.

The final map's matching (``pose_graph.MatchWorkers``) and, in the simulator, the ground truth's
scoring (``sim.runner``) run in processes of their own: ICP (kiss-icp) and numpy's small
per-viewpoint steps hold Python's lock, so threads would not run them side by side. The
processes fork from a server that has imported numpy, scipy and kiss-icp while the robot
explored (``forkserver``, where there is one), else they start by ``spawn``; both are safe
beside the ROS node's threads.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import multiprocessing.context
import multiprocessing.forkserver
import os
import signal
import sys
import types
from collections.abc import Iterator

LOG = logging.getLogger(__name__)

# What the server imports before it forks a process: the matching, and with it numpy, scipy
# and kiss-icp (0.6 s that a process started by ``spawn`` spends before its first match).
PRELOAD = ('frontier_tree_explorer.core.pose_graph',)


@contextlib.contextmanager
def main_script_hidden() -> Iterator[None]:
    """Start processes that do not run the caller's main script.

    A ``spawn`` process imports the parent's ``__main__`` by its path or name, which runs a
    script's top level again unless it is guarded by ``if __name__ == '__main__'``: a user's
    plain script that explores would explore again in each process (it did, three times over,
    until the processes refused to start processes themselves). The processes need nothing from
    it (their functions live in this package), so while they start ``__main__`` is an empty
    module.
    """
    main = sys.modules.get('__main__')
    sys.modules['__main__'] = types.ModuleType('__main__')
    try:
        yield
    finally:
        if main is not None:
            sys.modules['__main__'] = main


def leave_interrupts_to_parent() -> None:
    """A process's first step: ignore SIGINT, which Ctrl-C sends to the parent and its processes
    alike. The parent stops them as it unwinds (its pools' shutdown); interrupted themselves,
    they printed a traceback from their idle wait, or broke off a match the parent waited for.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def worker_context() -> multiprocessing.context.BaseContext:
    """How the processes start: forked from the server (``forkserver``, where there is one,
    preloaded with ``PRELOAD``), else ``spawn``."""
    if 'forkserver' not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context('spawn')
    context = multiprocessing.get_context('forkserver')
    context.set_forkserver_preload(list(PRELOAD))
    return context


def start_process_server() -> None:
    """Start the server the processes fork from, in the background, so that they start at once
    when they are needed (the refinement's at the end of the exploration).

    Does nothing where there is no ``forkserver``; a server that cannot start is logged, and
    the processes then start (or fail, and their work is done here) when asked for.
    """
    context = worker_context()
    if context.get_start_method() != 'forkserver':
        return
    try:
        with main_script_hidden():  # the server is given the main script's path to import
            multiprocessing.forkserver.ensure_running()
    except (OSError, RuntimeError) as exc:
        LOG.warning('the server of the matching processes did not start (%s)', exc)


def worker_count(requested: int) -> int:
    """Processes for ``refine.workers``: ``requested``, or for 0 one per core this process may
    use."""
    if requested > 0:
        return requested
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
