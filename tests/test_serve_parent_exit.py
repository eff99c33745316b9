"""``crossmon serve`` children end when the server process is gone, even if their graceful
shutdown hangs (an API process must not keep answering on the shared socket)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

# A child whose SIGTERM handler does nothing (a shutdown that never completes), watching a
# "parent" pid that is not its parent, so the watcher fires at once.
CHILD = textwrap.dedent(
    """
    import os, signal, sys, time
    from app.commands.serve import _exit_with_parent
    signal.signal(signal.SIGTERM, lambda *_: print("term", flush=True))
    hard = None if sys.argv[1] == "none" else float(sys.argv[1])
    _exit_with_parent(os.getppid() + 1_000_000, hard_exit_s=hard)
    time.sleep(30)
    """
)


def _run(hard: str, timeout_s: float) -> subprocess.CompletedProcess | None:
    try:
        return subprocess.run(
            [sys.executable, "-c", CHILD, hard], capture_output=True, text=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return None


def test_hung_shutdown_ends_after_the_hard_exit_delay():
    done = _run("0.5", timeout_s=20)
    assert done is not None, "the child outlived its hard-exit delay"
    assert done.returncode == 1
    assert "term" in done.stdout  # it was asked to stop first


def test_without_hard_exit_a_hung_shutdown_keeps_running():
    # the control: the same child without the hard exit is still alive after 3 s
    assert _run("none", timeout_s=3) is None
