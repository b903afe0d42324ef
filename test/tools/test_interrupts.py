"""SIGTERM stops a run as Ctrl-C does: cleanup runs, no process is left behind, exit code 143.

The process tests start a command-line tool with a tag in its environment, which every process
it starts inherits; they find those processes through ``/proc/<pid>/environ`` (Linux), send
the signal once the run has started its processes, and then look for any left running.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from frontier_tree_explorer.tools.interrupts import Terminated, stop_on_sigterm, stop_report

REPO = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 120  # for the run to start its processes (the hall's first steps: seconds)
STOP_TIMEOUT_S = 60  # for the tool to exit once signalled
GONE_TIMEOUT_S = 20  # for the processes it started to exit after it


# ----------------------------------------------------------------------------------------------
# the handler


def test_within_the_block_sigterm_raises_terminated_and_the_handler_comes_back() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with stop_on_sigterm():
        assert signal.getsignal(signal.SIGTERM) is not before
        with pytest.raises(Terminated) as caught:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5.0)  # the handler runs at the next bytecode; this never ends
    assert signal.getsignal(signal.SIGTERM) is before
    assert caught.value.code == 143  # uncaught, the process would exit with it
    assert stop_report(caught.value) == ('terminated', 143)


def test_ctrl_c_is_reported_as_an_interrupt() -> None:
    assert stop_report(KeyboardInterrupt()) == ('interrupted', 130)


def test_terminated_is_no_keyboard_interrupt() -> None:
    # Python 3.11 exits by SIGINT after a KeyboardInterrupt went through an exec of a string
    assert not issubclass(Terminated, KeyboardInterrupt)
    assert issubclass(Terminated, SystemExit)


def test_outside_the_main_thread_the_block_changes_nothing() -> None:
    before = signal.getsignal(signal.SIGTERM)
    seen: list[object] = []

    def inside() -> None:
        with stop_on_sigterm():
            seen.append(signal.getsignal(signal.SIGTERM))

    thread = threading.Thread(target=inside)
    thread.start()
    thread.join()
    assert seen == [before]


# ----------------------------------------------------------------------------------------------
# the tools, as processes


def _tagged(tag: str) -> list[tuple[int, str]]:
    """The processes whose environment holds ``tag``: (pid, command line)."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if tag.encode() in (entry / 'environ').read_bytes():
                cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
                found.append((int(entry.name), cmdline.strip()))
        except OSError:  # exited meanwhile, or not ours
            continue
    return found


@pytest.fixture
def tag() -> Iterator[str]:
    """A tag for the environment; any tagged process still running afterwards is killed."""
    value = f'FTE_INTERRUPT_TEST={uuid.uuid4().hex}'
    yield value
    for pid, _ in _tagged(value):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


def _start(tag: str, module: str, *args: str, pgroup: bool = False) -> subprocess.Popen:
    env = dict(os.environ)
    name, value = tag.split('=')
    env[name] = value
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + (
        [env['PYTHONPATH']] if env.get('PYTHONPATH') else []
    ))
    return subprocess.Popen(
        [sys.executable, '-m', module, *args], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, start_new_session=pgroup,
        preexec_fn=_default_sigint,
    )


def _default_sigint() -> None:
    """In the child, before its exec: Ctrl-C's default action. A shell's background job
    (``make test &``) inherits SIGINT ignored, and Python started so never raises on Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for_children(proc: subprocess.Popen, tag: str, count: int) -> None:
    """Wait until ``proc`` has started ``count`` processes (of any depth) and is still running."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f'the run ended before it was signalled: {proc.returncode}\n{out}\n{err}')
        if len([p for p in _tagged(tag) if p[0] != proc.pid]) >= count:
            return
        time.sleep(0.2)
    pytest.fail(f'the run did not start {count} processes in {START_TIMEOUT_S} s: {_tagged(tag)}')


def _stop_and_check(proc: subprocess.Popen, tag: str, sig: int, code: int, word: str,
                    pgroup: bool = False) -> None:
    """Signal ``proc`` (or its process group, as Ctrl-C does); check its exit and that nothing
    it started is left running."""
    if pgroup:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    out, err = proc.communicate(timeout=STOP_TIMEOUT_S)
    assert proc.returncode == code, f'{out}\n{err}'
    assert word in err, err
    assert 'Traceback' not in err, err
    deadline = time.monotonic() + GONE_TIMEOUT_S
    while _tagged(tag) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _tagged(tag) == [], 'left running after the tool exited'


linux_only = pytest.mark.skipif(not Path('/proc/self/environ').exists(),
                                reason='finds the processes through /proc')


@linux_only
@pytest.mark.slow
def test_sigterm_to_the_simulator_stops_the_processes_it_started(tag, tmp_path) -> None:
    # the hall: the explorer's match-ahead process and its server, the scoring process
    proc = _start(tag, 'frontier_tree_explorer.tools.sim_cli', '--map', 'hall',
                  '--out', str(tmp_path))
    _wait_for_children(proc, tag, 3)
    _stop_and_check(proc, tag, signal.SIGTERM, 143, 'terminated')


@linux_only
@pytest.mark.slow
def test_ctrl_c_to_the_simulator_stops_it_without_a_traceback(tag, tmp_path) -> None:
    # the terminal sends SIGINT to the whole process group: the tool's processes too
    proc = _start(tag, 'frontier_tree_explorer.tools.sim_cli', '--map', 'hall',
                  '--out', str(tmp_path), pgroup=True)
    _wait_for_children(proc, tag, 3)
    time.sleep(3.0)  # past their start: one interrupted while Python imports prints a traceback
    _stop_and_check(proc, tag, signal.SIGINT, 130, 'interrupted', pgroup=True)


@linux_only
@pytest.mark.slow
@pytest.mark.parametrize('sig, code, word', [(signal.SIGTERM, 143, 'terminated'),
                                             (signal.SIGINT, 130, 'interrupted')])
def test_a_signal_to_the_bench_alone_stops_its_workers_at_once(tag, tmp_path, sig, code,
                                                              word) -> None:
    # a signal to the bench's process only: its workers, which did not get it, stop too
    # instead of finishing their runs (the hall: half a minute each) or taking the runs queued
    # behind them (four runs on two workers: a worker that survived its SIGTERM took the next)
    proc = _start(tag, 'frontier_tree_explorer.tools.bench_cli', '--map', 'hall',
                  '--starts', '0-3', '--strategies', 'bfs', '--jobs', '2', '--no-progress',
                  '--out', str(tmp_path))
    _wait_for_children(proc, tag, 3)  # the resource tracker and two workers
    time.sleep(3.0)  # the workers into their runs
    t0 = time.monotonic()
    _stop_and_check(proc, tag, sig, code, word)
    assert time.monotonic() - t0 < 15.0, 'the bench waited for its runs to end'


@linux_only
@pytest.mark.slow
def test_sigterm_to_the_replay_stops_the_explorers_processes(tag, tmp_path) -> None:
    # played at the bag's own speed, so that it is still running when signalled
    proc = _start(tag, 'frontier_tree_explorer.tools.bag_replay',
                  str(REPO / 'bags' / 'small_room'), '--out', str(tmp_path), '--rate', '1',
                  '--no-progress')
    _wait_for_children(proc, tag, 2)  # the match-ahead process's server and the tracker
    _stop_and_check(proc, tag, signal.SIGTERM, 143, 'terminated')


@linux_only
@pytest.mark.slow
def test_sigterm_to_the_demo_stops_both_nodes(tag, tmp_path) -> None:
    pytest.importorskip('rclpy')
    proc = _start(tag, 'frontier_tree_explorer.tools.demo', '--out', str(tmp_path))
    _wait_for_children(proc, tag, 2)  # the fake robot and the explorer
    time.sleep(2.0)  # the nodes up, their signal handlers set
    _stop_and_check(proc, tag, signal.SIGTERM, 143, 'terminated')
