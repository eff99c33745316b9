"""The forked job process on its own (worker/executor.py): no database, ~1 s."""

from __future__ import annotations

import os
import signal
import time

import pytest

from worker.executor import Executor, ExecutorDiedError, JobTimeoutError

_calls = [0]  # lives in the executor's memory


def _serve(request):
    _calls[0] += 1
    if request == "spin":
        while True:
            pass
    if request == "exit":
        os._exit(3)
    if request == "hog":
        hoard = []
        try:
            while len(hoard) < 1500:  # a broken limit fails the test, not the machine
                hoard.append(bytearray(1 << 20))
            return "no limit", True
        except MemoryError:
            del hoard
            return "oom", False
    return (request, os.getpid(), _calls[0]), True


def test_long_lived_killed_at_timeout_and_replaced():
    ex = Executor(_serve, memory_mb=0)
    try:
        (_, pid1, n1), (_, pid2, n2) = ex.call("a", 5), ex.call("b", 5)
        assert pid1 == pid2 != os.getpid() and (n1, n2) == (1, 2)  # state kept between jobs
        os.kill(pid1, signal.SIGTERM)  # ignored: the worker decides what a stop means
        t0 = time.monotonic()
        with pytest.raises(JobTimeoutError):
            ex.call("spin", 0.5)
        assert 0.5 <= time.monotonic() - t0 < 2.0
        assert not ex.alive
        _, pid3, n3 = ex.call("c", 5)  # a fresh executor
        assert pid3 != pid1 and n3 == 1
        with pytest.raises(ExecutorDiedError, match="exited with status 3"):
            ex.call("exit", 5)
        assert ex.call("d", 5)[0] == "d"
    finally:
        ex.close()
    assert not ex.alive


def test_memory_limit_contained():
    ex = Executor(_serve, memory_mb=400)
    try:
        _, pid, _ = ex.call("a", 5)
        assert ex.call("hog", 20) == "oom"  # MemoryError in the executor, not here
        assert not ex.alive  # it ended itself after the answer
        assert ex.call("b", 5)[1] != pid
    finally:
        ex.close()
