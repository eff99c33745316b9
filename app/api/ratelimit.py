"""Request-rate limits per client (gateway key, user, IP) with a sliding window.

State is per API process: with several API processes behind a load balancer each enforces the
limit on its own share of the traffic (the effective limit is limit × processes). That is the
honest trade-off of needing no shared store; put a proxy limit in front for a hard global cap.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque


class SlidingWindowLimiter:
    """At most ``limit`` hits per ``window_s`` seconds for each key."""

    def __init__(self, limit: int, window_s: float = 60.0, *, max_keys: int = 100_000) -> None:
        self.limit = limit
        self.window_s = window_s
        self.max_keys = max_keys
        self._hits: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def hit(self, key: str, *, now: float | None = None) -> float | None:
        """Record a hit for ``key``; None if allowed, else the seconds until one is allowed.

        A refused hit is not recorded, so a client that backs off as told gets through.
        """
        if self.limit <= 0:
            return None
        now = time.monotonic() if now is None else now
        with self._lock:
            window = self._hits.get(key)
            if window is None:
                if len(self._hits) >= self.max_keys:
                    self._evict(now)
                window = self._hits[key] = deque()
            while window and window[0] <= now - self.window_s:
                window.popleft()
            if len(window) >= self.limit:
                return max(window[0] + self.window_s - now, 0.001)
            window.append(now)
            return None

    def _evict(self, now: float) -> None:
        stale = [k for k, w in self._hits.items() if not w or w[-1] <= now - self.window_s]
        for key in stale:
            del self._hits[key]
        if len(self._hits) >= self.max_keys:  # every key active: forget the oldest half
            for key in list(self._hits)[: self.max_keys // 2]:
                del self._hits[key]


def retry_after_header(seconds: float) -> dict[str, str]:
    """The ``Retry-After`` header (whole seconds, at least 1) for a refused request."""
    return {"Retry-After": str(max(1, math.ceil(seconds)))}


def _upload_limiters(app_state: object) -> tuple[SlidingWindowLimiter, SlidingWindowLimiter]:
    """Per-IP and per-client (gateway key or user) upload limiters, one pair per app."""
    if not hasattr(app_state, "upload_limiters"):
        limit = app_state.settings.upload_rate_per_minute  # type: ignore[attr-defined]
        app_state.upload_limiters = (  # type: ignore[attr-defined]
            SlidingWindowLimiter(limit),
            SlidingWindowLimiter(limit),
        )
    return app_state.upload_limiters  # type: ignore[attr-defined]


def check_upload_rate(request: object, *, ip: str | None = None, client: str | None = None) -> None:
    """Count one upload for ``ip`` and/or ``client``; 429 with Retry-After when over the limit.

    Called by the upload dependency before the body is read, so a refused upload costs no
    body transfer and stores nothing. ``CROSSMON_UPLOAD_RATE_PER_MINUTE`` (0: no limit).
    """
    from app.api.problems import ProblemError

    by_ip, by_client = _upload_limiters(request.app.state)  # type: ignore[attr-defined]
    wait = None
    if ip is not None:
        wait = by_ip.hit(ip)
    if wait is None and client is not None:
        wait = by_client.hit(client)
    if wait is not None:
        raise ProblemError(
            429,
            "rate_limited",
            "too many uploads; wait and try again",
            headers=retry_after_header(wait),
        )
