"""A forked job process with a time and a memory limit (docs/queue.md, "Limits").

The worker process forks one long-lived *executor* and sends it one job at a time over a pipe;
the executor runs the job (handler and fenced completion) and answers with a small dict. The
worker keeps the heartbeat and is the supervisor:

* **time:** the worker waits at most ``timeout_s`` for the answer, then SIGKILLs the executor
  (a CPU loop in C code cannot ignore it) and forks a new one for the next job;
* **memory:** the executor sets ``RLIMIT_DATA`` on itself (heap and anonymous mappings, Linux
  >= 4.7), so an unbounded allocation raises ``MemoryError`` (or kills) the executor only;
* **crash:** an executor that dies (segfault, ``os._exit``, OOM killer) is seen as an EOF on
  its pipe; the worker records the failure and forks a new one.

Why one long-lived executor rather than a fork per job: the executor keeps its caches
(reference sets, file store, database connections) from job to job, so the per-job cost is
one pipe round trip (~0.1 ms); a fork (10-25 ms with the pipeline loaded) and new database
connections are paid only after a job was killed or crashed.

The executor dies with the worker (``PR_SET_PDEATHSIG``), ignores SIGINT/SIGTERM (the
worker decides what a stop means) and leaves through ``os._exit`` (no inherited finalizers,
no flush of the parent's buffers or connections).
"""

from __future__ import annotations

import contextlib
import ctypes
import mmap
import os
import pickle
import resource
import select
import signal
import struct
import time
from collections.abc import Callable
from typing import Any

_LEN = struct.Struct("!I")
_PR_SET_PDEATHSIG = 1
MEMORY_EXIT_STATUS = 75  # the executor ran out of memory outside the job's own handling


class JobTimeoutError(Exception):
    """The job ran past its time limit; the executor was killed."""


class ExecutorDiedError(Exception):
    """The executor exited or was killed while running the job (no answer)."""

    def __init__(self, reason: str, max_rss_mb: float) -> None:
        super().__init__(reason)
        self.reason = reason
        self.max_rss_mb = max_rss_mb

    @property
    def out_of_memory(self) -> bool:
        return self.reason == f"exited with status {MEMORY_EXIT_STATUS}"


class SharedFloat:
    """One float in shared memory, visible to a forked child (the lease's end, monotonic s)."""

    def __init__(self, value: float = 0.0) -> None:
        self._buf = mmap.mmap(-1, 8)  # anonymous MAP_SHARED: survives fork, shared both ways
        self.set(value)

    def set(self, value: float) -> None:
        self._buf[:8] = struct.pack("d", value)

    def get(self) -> float:
        return struct.unpack("d", self._buf[:8])[0]


def _write_frame(fd: int, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_LEN.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view) :]


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes | None:
    """``n`` bytes from ``fd``; None on EOF; raises TimeoutError past ``deadline``."""
    chunks: list[bytes] = []
    while n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError
        chunk = os.read(fd, n)
        if not chunk:
            return None
        chunks.append(chunk)
        n -= len(chunk)
    return b"".join(chunks)


def _read_frame(fd: int, deadline: float | None) -> Any:
    head = _read_exact(fd, _LEN.size, deadline)
    if head is None:
        return None
    body = _read_exact(fd, _LEN.unpack(head)[0], deadline)
    return None if body is None else pickle.loads(body)


def _die_with_parent(parent_pid: int) -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the pipe's EOF still ends an idle executor
        pass
    if os.getppid() != parent_pid:  # the worker died before prctl took effect
        os._exit(0)


def _limit_memory(memory_mb: int) -> None:
    if memory_mb > 0:
        limit = int(memory_mb) * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_DATA, (limit, limit))


def _describe(status: int) -> str:
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            name = signal.Signals(sig).name
        except ValueError:
            name = str(sig)
        return f"killed by {name}"
    return f"exited with status {os.WEXITSTATUS(status)}"


class Executor:
    """One forked job process; :meth:`call` sends a request and waits for the answer.

    Parameters
    ----------
    serve
        Runs in the executor: ``serve(request) -> (answer, keep_going)``; ``keep_going=False``
        ends the executor after the answer (e.g. after a ``MemoryError``: a fresh heap).
    on_start
        Runs in the executor right after the fork (drop inherited connection pools).
    memory_mb
        ``RLIMIT_DATA`` of the executor, MB; 0 for none. Includes what the worker had
        loaded at fork time (~260 MB with the pipeline imported).
    """

    def __init__(
        self,
        serve: Callable[[Any], tuple[Any, bool]],
        *,
        on_start: Callable[[], None] | None = None,
        memory_mb: int = 0,
    ) -> None:
        self.serve, self.on_start, self.memory_mb = serve, on_start, memory_mb
        self.pid: int | None = None
        self._req_w = self._res_r = -1
        self.started = 0  # forks so far (1 + restarts)
        self.fork_s = 0.0  # time of the last fork, s

    # -------------------------------------------------------------------- the child side
    def _child(self, req_r: int, res_w: int, parent_pid: int) -> None:
        code = 0
        try:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            _die_with_parent(parent_pid)
            if self.on_start is not None:
                self.on_start()
            _limit_memory(self.memory_mb)
            while True:
                request = _read_frame(req_r, None)
                if request is None:  # the worker closed the pipe: done
                    break
                answer, keep_going = self.serve(request)
                _write_frame(res_w, (answer, keep_going))
                if not keep_going:
                    break
        except MemoryError:
            code = MEMORY_EXIT_STATUS
        except BaseException:
            code = 70
        os._exit(code)

    # ------------------------------------------------------------------- the parent side
    @property
    def alive(self) -> bool:
        return self.pid is not None

    def start(self) -> None:
        """Fork the executor. Call it while no other thread of this process runs."""
        t0 = time.perf_counter()
        req_r, req_w = os.pipe()
        res_r, res_w = os.pipe()
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child never returns
            os.close(req_w)
            os.close(res_r)
            self._child(req_r, res_w, parent)
        os.close(req_r)
        os.close(res_w)
        self.pid, self._req_w, self._res_r = pid, req_w, res_r
        self.started += 1
        self.fork_s = time.perf_counter() - t0

    def call(self, request: Any, timeout_s: float | None) -> Any:
        """Send ``request``, return the answer.

        Raises
        ------
        JobTimeoutError
            No answer within ``timeout_s`` (> 0): the executor was SIGKILLed.
        ExecutorDiedError
            The executor ended without answering (crash, memory kill).
        """
        if self.pid is None:
            self.start()
        deadline = time.monotonic() + timeout_s if timeout_s else None
        try:
            _write_frame(self._req_w, request)
            answer = _read_frame(self._res_r, deadline)
        except TimeoutError:
            self.kill()
            raise JobTimeoutError() from None
        except BrokenPipeError:
            answer = None
        if answer is None:  # EOF: it died
            reason, rss = self._reap(block=True)
            raise ExecutorDiedError(reason, rss)
        answer, keep_going = answer
        if not keep_going:  # it answered and is ending itself
            self._reap(block=True)
        return answer

    def _reap(self, *, block: bool) -> tuple[str, float]:
        pid, self.pid = self.pid, None
        for fd in (self._req_w, self._res_r):
            if fd >= 0:
                os.close(fd)
        self._req_w = self._res_r = -1
        if pid is None:
            return "not running", 0.0
        try:
            _, status, usage = os.wait4(pid, 0 if block else os.WNOHANG)
        except ChildProcessError:
            return "already reaped", 0.0
        return _describe(status), usage.ru_maxrss / 1024.0

    def kill(self) -> None:
        """SIGKILL the executor and reap it (no-op when not running)."""
        if self.pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGKILL)
            self._reap(block=True)

    def close(self, timeout_s: float = 2.0) -> None:
        """End an idle executor: EOF on its pipe, then SIGKILL if it lingers."""
        if self.pid is None:
            return
        os.close(self._req_w)
        self._req_w = -1
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            pid, _ = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.pid = None
                os.close(self._res_r)
                self._res_r = -1
                return
            time.sleep(0.01)
        self.kill()
