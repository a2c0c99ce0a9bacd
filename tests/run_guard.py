"""The suite's guard against hung tests (issue 37): every test ends within its bound, and nothing it
started outlives it. A pytest plugin, loaded by tests/conftest.py (``pytest_plugins``).

The bound of a test is pytest-timeout's (``timeout`` in pyproject.toml, or a ``timeout`` marker);
its ``signal`` method raises in the main thread at the bound. What this module adds, and why:

1. **The bound covers a failed test's teardown too.** pytest-timeout cancels its timer in
   ``pytest_exception_interact``, a hook pytest calls for every failure, not only under ``--pdb``
   (pytest-dev/pytest-timeout#196): the teardown of a failed test ran without any bound. That is how
   a failed flight test hung the suite: its agents, left flying, were cancelled by pytest-asyncio's
   teardown and each waited 600 s for a vehicle that was already stopped. Here the timer stays
   armed through that hook (unless ``--pdb`` is in use).
2. **An async test is cancelled, not interrupted.** pytest-timeout's handler raises ``Failed`` in
   whatever runs when SIGALRM arrives: in an event loop that may be inside some task's step (the
   task swallows it and the test hangs on), and it leaves the test's coroutine pending, its
   ``finally`` blocks unrun. When a loop is running, the handler instead prints the threads' and
   tasks' stacks and cancels the test's own task: its cleanup (``finally``, exit stacks) runs with
   its fixtures still alive, and the test fails with ``CancelledError: Timeout (>N s) ...``.
3. **A watchdog thread ends what the signal cannot** (native code, a loop that never returns to
   Python, a cleanup that hangs in turn): a test still running ``SWARMCTL_TEST_WATCHDOG_GRACE_S``
   (default 20) seconds past its bound has its stacks dumped (faulthandler), the processes it
   started killed, and this pytest process ends (``os._exit``). Under pytest-xdist the worker is
   replaced and the suite goes on (``worker 'gw0' crashed while running ...``); serially the run
   ends there. Either way stderr names the test and says why, and the run's summary lists it.
4. **Nothing a test starts outlives it.** Every process the suite starts inherits
   ``SWARMCTL_TEST_TAGS`` (this pytest process, the test then running) from the environment;
   /proc/PID/environ finds them even when their parent died or they are in
   a session of their own (the brokers, the CLI's agents). After each test's teardown, its processes
   still alive after :data:`EXIT_WAIT_S` are ended (TERM, then KILL) and listed in the run's summary;
   at the end of the run, anything of the run still alive is. The ports a test's processes bound
   are released with them (the in-process ones with the test's own cleanup, or at the latest with
   this process).
5. **An async test leaves no task behind.** Before pytest-asyncio closes a test's loop (which
   cancels leftover tasks once and waits for them without a bound), the tasks the test left are
   cancelled, repeatedly, for at most :data:`TASK_SWEEP_S`.
6. **The process exits.** A thread left blocked (an executor thread in a MAVSDK call) keeps Python
   from exiting after pytest is done; :data:`EXIT_GRACE_S` after the end, the process exits anyway,
   with pytest's exit status, after naming the threads (not a pytest-xdist worker: the controller
   ends those that do not exit; not when pytest runs inside another program, as mutmut's
   ``pytest.main``, which goes on after it).
"""

from __future__ import annotations

import asyncio
import contextlib
import faulthandler
import os
import signal
import sys
import tempfile
import threading
import time
import traceback
import uuid
from pathlib import Path

import pytest
import pytest_timeout

RUN_ENV = "SWARMCTL_TEST_RUN"  # the pytest run (the controller under xdist)
#: Who started a process: the tags of the pytest processes running tests ("<run>/<worker>") and of
#: the test then running ("<run>/<worker>::<nodeid>"), joined by _SEP; a pytest started by a test
#: (tests/test_harness.py) adds its own to the ones it inherited, so its processes are the test's too.
TAGS_ENV = "SWARMCTL_TEST_TAGS"
_SEP = "\x1f"
LOG_ENV = "SWARMCTL_TEST_GUARD_LOG"  # file the workers append their reports to; the controller prints it
GRACE_ENV = "SWARMCTL_TEST_WATCHDOG_GRACE_S"

#: Seconds past a test's bound before the watchdog ends the process (the issue's target: bound + 30 s).
WATCHDOG_GRACE_S = float(os.environ.get(GRACE_ENV, "20"))
#: Seconds a test's processes get to exit on their own after its teardown (a CLI's agents, told by
#: the parent-death signal) before they are ended.
EXIT_WAIT_S = 3.0
#: Seconds the leftover tasks of an async test get, cancelled again and again, before its loop closes.
TASK_SWEEP_S = 20.0
#: Seconds after pytest is done before a process that has not exited is ended.
EXIT_GRACE_S = float(os.environ.get("SWARMCTL_TEST_EXIT_GRACE_S", "30"))

_INTERACTING = pytest.StashKey[bool]()  # inside pytest_exception_interact
_OWN_LOG = pytest.StashKey[str]()  # the controller's report file
_EXIT = pytest.StashKey[int]()  # pytest's exit status, for the exit guard
_IS_WORKER = "PYTEST_XDIST_WORKER" in os.environ


# ------------------------------------------------------------------------------------------ processes

def _environ(pid: int) -> dict[str, str] | None:
    try:
        data = Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return None
    if b"SWARMCTL_TEST_" not in data:
        return {}
    env = {}
    for item in data.split(b"\0"):
        key, sep, value = item.partition(b"=")
        if sep and key.startswith(b"SWARMCTL_TEST_"):
            env[key.decode()] = value.decode(errors="replace")
    return env


def _alive(pid: int) -> bool:
    """Running (a zombie, dead and not yet reaped, holds no port and counts as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rpartition(")")[2].split()[0] != "Z"


def describe(pid: int) -> str:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        cmd = "?"
    return f"{pid} {cmd[:160]}"


def started_processes(node: str | None = None, run: str | None = None) -> list[int]:
    """The live processes whose environment says they were started (directly or not) by this test
    process, during its test ``node`` if given; or by any test process of the run ``run``."""
    me = os.getpid()
    if run is None and _owner is None:
        return []
    found = []
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        env = _environ(int(entry.name))
        if not env or TAGS_ENV not in env:
            continue
        tags = env[TAGS_ENV].split(_SEP)
        if run is not None:
            if not any(t.startswith(f"{run}/") for t in tags):
                continue
        elif (f"{_owner}::{node}" if node is not None else _owner) not in tags:
            continue
        if _alive(int(entry.name)):
            found.append(int(entry.name))
    return found


def end_processes(pids: list[int], term_wait_s: float = 3.0) -> list[str]:
    """SIGTERM ``pids`` (the whole group of one that leads its own), SIGKILL what is left after
    ``term_wait_s``; returns their descriptions."""
    described = [describe(p) for p in pids]
    own_group = os.getpgrp()

    def send(sig: int) -> None:
        for pid in pids:
            with contextlib.suppress(OSError):
                if os.getpgid(pid) == pid and pid != own_group:
                    os.killpg(pid, sig)
                else:
                    os.kill(pid, sig)

    send(signal.SIGTERM)
    deadline = time.monotonic() + term_wait_s
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    if any(_alive(p) for p in pids):
        send(signal.SIGKILL)
        deadline = time.monotonic() + 5.0
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.05)
    return described


def _log(text: str) -> None:
    """Append to the run's report (printed by the controller at the end)."""
    if path := os.environ.get(LOG_ENV):
        with contextlib.suppress(OSError), open(path, "a") as f:
            f.write(text)


# ------------------------------------------------------------------------------------------ watchdog

class _Watchdog(threading.Thread):
    """Ends this pytest process when its current test outlives its bound by the grace."""

    def __init__(self, config: pytest.Config) -> None:
        super().__init__(name="swarmctl test watchdog", daemon=True)
        self.config = config
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._item: tuple[str, float, float] | None = None  # nodeid, start (monotonic), bound [s]

    def watch(self, nodeid: str, bound_s: float) -> None:
        with self._lock:
            self._item = (nodeid, time.monotonic(), bound_s)
        self._wake.set()

    def done(self) -> None:
        with self._lock:
            self._item = None

    def run(self) -> None:
        while True:
            with self._lock:
                item = self._item
            if item is None:
                self._wake.wait()
                self._wake.clear()
                continue
            nodeid, start, bound_s = item
            left = start + bound_s + WATCHDOG_GRACE_S - time.monotonic()
            if left > 0:
                self._wake.wait(min(left, 1.0))
                self._wake.clear()
                continue
            with self._lock:
                if self._item is not item:
                    continue
            self._fire(nodeid, time.monotonic() - start, bound_s)

    def _fire(self, nodeid: str, elapsed_s: float, bound_s: float) -> None:
        capman = self.config.pluginmanager.getplugin("capturemanager")
        with contextlib.suppress(Exception):
            capman.suspend_global_capture(in_=True)  # stderr is the terminal's (or the controller's) again
        where = f"pytest-xdist worker {os.environ['PYTEST_XDIST_WORKER']}" if _IS_WORKER else "this pytest run"
        why = (f"{nodeid} was still running {elapsed_s:.0f} s after it started: its bound is {bound_s:g} s "
               f"(pytest-timeout) and the watchdog's grace {WATCHDOG_GRACE_S:g} s; the timeout did not end it "
               "(a blocked thread, native code, or a cleanup that hangs in turn)")
        sys.stderr.write(f"\n{'+' * 30} swarmctl watchdog (tests/run_guard.py) {'+' * 30}\n{why}.\n"
                         f"Ending {where}; the stacks of its threads:\n")
        sys.stderr.flush()
        with contextlib.suppress(Exception):
            faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        killed = end_processes(started_processes(), term_wait_s=1.0)
        tail = "".join(f"    ended: {d}\n" for d in killed)
        sys.stderr.write(f"{tail}{'+' * 99}\n")
        sys.stderr.flush()
        _log(f"{nodeid}: ENDED BY THE WATCHDOG\n    {why}\n{tail}")
        if path := self.config.stash.get(_OWN_LOG, None):  # serially: no summary will print it
            with contextlib.suppress(OSError):
                os.unlink(path)
        os._exit(3)


_watchdog: _Watchdog | None = None
_owner: str | None = None  # this process's tag, when it runs tests
_tags = ""  # the tags it inherited


# ------------------------------------------------------------------------------------------ hooks

def pytest_configure(config: pytest.Config) -> None:
    global _watchdog, _owner, _tags
    controller = not hasattr(config, "workerinput")
    if controller:
        os.environ[RUN_ENV] = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
        fd, path = tempfile.mkstemp(prefix="swarmctl-guard-", suffix=".txt")  # its own, even in a nested run
        os.close(fd)
        os.environ[LOG_ENV] = path
        config.stash[_OWN_LOG] = path
    distributed = controller and bool(getattr(config.option, "numprocesses", None))
    if not distributed:  # this process runs the tests
        _owner = f"{os.environ[RUN_ENV]}/{os.environ.get('PYTEST_XDIST_WORKER', 'main')}"
        _tags = os.environ.get(TAGS_ENV, "")
        os.environ[TAGS_ENV] = _SEP.join(filter(None, (_tags, _owner)))
        _watchdog = _Watchdog(config)
        _watchdog.start()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem):
    if _owner is None:
        yield
        return
    os.environ[TAGS_ENV] = _SEP.join(filter(None, (_tags, _owner, f"{_owner}::{item.nodeid}")))
    try:
        yield
    finally:
        if _watchdog is not None:
            _watchdog.done()
        _end_leftovers(item.nodeid)
        os.environ[TAGS_ENV] = _SEP.join(filter(None, (_tags, _owner)))


def _end_leftovers(nodeid: str) -> None:
    pids = started_processes(node=nodeid)
    deadline = time.monotonic() + EXIT_WAIT_S
    while pids and time.monotonic() < deadline:
        time.sleep(0.1)
        pids = [p for p in pids if _alive(p)]
    if pids:
        ended = end_processes(pids)
        _log(f"{nodeid}: left {len(ended)} process(es) running after its teardown; ended:\n"
             + "".join(f"    {d}\n" for d in ended))


@pytest.hookimpl(tryfirst=True, optionalhook=True)
def pytest_timeout_set_timer(item: pytest.Item, settings):
    """pytest-timeout's timer, asyncio-aware (module docstring, 2), with the watchdog behind it."""
    if _watchdog is not None:
        _watchdog.watch(item.nodeid, settings.timeout)
    if settings.method != "signal" or threading.current_thread() is not threading.main_thread():
        return None  # pytest-timeout's own

    def on_alarm(signum, frame):
        __tracebackhide__ = True
        if not settings.disable_debugger_detection and pytest_timeout.is_debugging():
            return
        loop = asyncio.events._get_running_loop()
        task = _test_task(item, loop) if loop is not None else None
        if task is None:
            pytest_timeout.timeout_sigalrm(item, settings)  # raises Failed here
            return
        why = (f"Timeout (>{settings.timeout:g}s): {item.nodeid} cancelled by tests/run_guard.py "
               "(its cleanup runs; the stacks are in its captured stderr)")
        _print_stacks(why, loop)
        loop.call_soon_threadsafe(task.cancel, why)

    def cancel():
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, signal.SIG_DFL)

    item.cancel_timeout = cancel
    signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, settings.timeout)
    return True


def _test_task(item: pytest.Item, loop: asyncio.AbstractEventLoop) -> asyncio.Task | None:
    """The task pytest-asyncio runs ``item``'s coroutine in, if it is pending."""
    fn = getattr(item, "obj", None)
    codes = {getattr(f, "__code__", None) for f in (fn, getattr(fn, "__wrapped__", None)) if f is not None}
    codes.discard(None)
    for task in asyncio.all_tasks(loop):
        if getattr(task.get_coro(), "cr_code", None) in codes and not task.done():
            return task
    return None


def _print_stacks(title: str, loop: asyncio.AbstractEventLoop) -> None:
    out = sys.stderr  # the test's captured stderr: shown with its failure
    out.write(f"{'+' * 20} {title} {'+' * 20}\n")
    names = {t.ident: t.name for t in threading.enumerate()}
    for ident, frame in sys._current_frames().items():
        out.write(f"--- thread {names.get(ident, ident)}\n{''.join(traceback.format_stack(frame))}")
    for task in asyncio.all_tasks(loop):
        out.write(f"--- task {task.get_name()}: {task.get_coro()!r}\n")
        with contextlib.suppress(Exception):
            task.print_stack(limit=8, file=out)


@pytest.hookimpl(hookwrapper=True)
def pytest_exception_interact(node, call, report):
    node.stash[_INTERACTING] = True
    if node.config.getoption("usepdb", False):
        pytest_enter_pdb()
    try:
        yield
    finally:
        node.stash[_INTERACTING] = False


def pytest_enter_pdb() -> None:
    """No watchdog while someone debugs (pytest-timeout stops its timer too)."""
    if _watchdog is not None:
        _watchdog.done()


@pytest.hookimpl(tryfirst=True, optionalhook=True)
def pytest_timeout_cancel_timer(item):
    """Keep the timer through pytest-timeout's own cancel in ``pytest_exception_interact`` (module
    docstring, 1): the teardown of a failed test stays bounded. Under --pdb, cancel as it does."""
    if item.stash.get(_INTERACTING, False) and not item.config.getoption("usepdb", False):
        return True
    return None


@pytest.fixture(autouse=True)
def _no_task_outlives_its_test(request):
    """An async test's leftover tasks are cancelled, with a bound, before its loop closes (module
    docstring, 5)."""
    if request.node.get_closest_marker("asyncio") is not None:
        request.getfixturevalue("_leftover_tasks_cancelled")
    yield


@pytest.fixture
async def _leftover_tasks_cancelled(request):
    yield
    me = asyncio.current_task()
    left = {t for t in asyncio.all_tasks() if t is not me and not t.done()}
    if not left:
        return
    from agent_support import agents_flying, cancel_agents  # agents first: their links wait for their commands

    loop = asyncio.get_running_loop()
    names = sorted(t.get_name() for t in left)
    if agents := agents_flying(left):
        await cancel_agents(agents)
        _log(f"{request.node.nodeid}: left {len(agents)} agent(s) flying after its teardown; cancelled, their "
             f"links closed: {[a.drone.id for a in agents]}\n")
    deadline = loop.time() + TASK_SWEEP_S
    while (left := {t for t in asyncio.all_tasks() if t is not me and not t.done()}) and loop.time() < deadline:
        for t in left:
            t.cancel("the test is over (tests/run_guard.py)")
        await asyncio.wait(left, timeout=min(1.0, max(0.01, deadline - loop.time())))
    if left:
        pytest.fail(f"{len(left)} task(s) still running {TASK_SWEEP_S:g} s after the test, cancelled again and "
                    f"again: {sorted(t.get_name() for t in left)} (of {names})", pytrace=False)


def pytest_sessionfinish(session, exitstatus) -> None:
    session.config.stash[_EXIT] = int(exitstatus)
    if _watchdog is not None:
        _watchdog.done()
    run = os.environ.get(RUN_ENV)
    if hasattr(session.config, "workerinput") or not run:
        return
    pids = started_processes(run=run)  # the controller: every test process of the run is done
    if pids:
        ended = end_processes(pids)
        _log("the run's end: processes its tests started were still alive; ended:\n"
             + "".join(f"    {d}\n" for d in ended))


def _pytest_is_the_program() -> bool:
    """pytest is this process's program (``pytest``, ``python -m pytest``), not called by another's."""
    prog = Path(sys.argv[0]) if sys.argv and sys.argv[0] else None
    return prog is not None and (prog.name in ("pytest", "py.test") or prog.parent.name == "pytest")


def pytest_terminal_summary(terminalreporter, config) -> None:
    path = config.stash.get(_OWN_LOG, None)
    if path is None or not os.path.exists(path):
        return
    text = Path(path).read_text()
    if text:
        terminalreporter.section("tests/run_guard.py: hung tests ended, processes left running")
        terminalreporter.write(text)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config) -> None:
    if path := config.stash.get(_OWN_LOG, None):
        with contextlib.suppress(OSError):
            os.unlink(path)
    if hasattr(config, "workerinput"):  # a worker lives on until the controller is done (it ends them)
        return
    if not _pytest_is_the_program():  # a host (mutmut) calls pytest.main and goes on: its life is its own
        return
    status = config.stash.get(_EXIT, 1)

    def exit_anyway() -> None:
        time.sleep(EXIT_GRACE_S)
        stuck = [t for t in threading.enumerate() if t is not threading.current_thread() and not t.daemon
                 and t is not threading.main_thread()]
        sys.stderr.write(f"\ntests/run_guard.py: pytest ended {EXIT_GRACE_S:g} s ago and this process has not exited "
                         f"(threads that keep it: {[t.name for t in stuck]}): exiting with status {status}\n")
        with contextlib.suppress(Exception):
            faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stderr.flush()
        os._exit(status)

    threading.Thread(target=exit_anyway, name="swarmctl exit guard", daemon=True).start()
