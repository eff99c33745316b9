"""The sliding-window rate limiter."""

from __future__ import annotations

from app.api.ratelimit import SlidingWindowLimiter, retry_after_header


def test_limit_per_key_and_window() -> None:
    limiter = SlidingWindowLimiter(3, window_s=60.0)
    assert [limiter.hit("a", now=t) for t in (0.0, 1.0, 2.0)] == [None, None, None]
    wait = limiter.hit("a", now=3.0)
    assert wait is not None and abs(wait - 57.0) < 1e-9
    assert limiter.hit("b", now=3.0) is None  # other keys are independent
    assert limiter.hit("a", now=60.5) is None  # the first hit left the window


def test_refused_hits_do_not_extend_the_wait() -> None:
    limiter = SlidingWindowLimiter(1, window_s=10.0)
    assert limiter.hit("k", now=0.0) is None
    for t in (1.0, 2.0, 3.0):
        assert limiter.hit("k", now=t) is not None
    assert limiter.hit("k", now=10.01) is None


def test_zero_limit_disables() -> None:
    limiter = SlidingWindowLimiter(0)
    assert all(limiter.hit("k", now=float(i)) is None for i in range(100))


def test_key_table_is_bounded() -> None:
    limiter = SlidingWindowLimiter(5, window_s=1.0, max_keys=10)
    for i in range(100):
        limiter.hit(f"ip{i}", now=float(i))
    assert len(limiter._hits) <= 10


def test_retry_after_is_whole_seconds_at_least_one() -> None:
    assert retry_after_header(0.2) == {"Retry-After": "1"}
    assert retry_after_header(56.01) == {"Retry-After": "57"}


def test_upload_rate_is_per_ip_and_per_client() -> None:
    """check_upload_rate: a key is limited across IPs, an IP across keys (429 + Retry-After)."""
    from types import SimpleNamespace

    import pytest

    from app.api.problems import ProblemError
    from app.api.ratelimit import check_upload_rate

    request = SimpleNamespace(
        app=SimpleNamespace(
            state=SimpleNamespace(settings=SimpleNamespace(upload_rate_per_minute=2))
        )
    )
    check_upload_rate(request, ip="10.0.0.1", client="key:1")
    check_upload_rate(request, ip="10.0.0.2", client="key:1")
    with pytest.raises(ProblemError) as exc:  # the same key from a third IP
        check_upload_rate(request, ip="10.0.0.3", client="key:1")
    assert exc.value.status == 429 and int(exc.value.headers["Retry-After"]) >= 1
    check_upload_rate(request, ip="10.0.0.1", client="key:2")  # 10.0.0.1: its 2nd upload
    with pytest.raises(ProblemError):  # 10.0.0.1 a third time, with yet another key
        check_upload_rate(request, ip="10.0.0.1", client="key:3")
