"""Acceptance 10: the one-command run, end to end, with the real processes.

``crossmon serve`` on a free port with a temporary data directory (SQLite, one worker
process), a crossing and a gateway key made with the CLI, a synthetic passage uploaded with
httpx, then its status polled until ``done`` with indicators.
"""

from __future__ import annotations

import importlib
import time

import httpx
import pytest

from tests.api.server import cli, serve

CODE = "HOR-22A"


def _pipeline_missing() -> str | None:
    """Why the real pipeline cannot run yet (None once it can)."""
    try:
        importlib.import_module("app.processing.pipeline").analyse_passage  # noqa: B018
        importlib.import_module("worker.jobs").analyse  # noqa: B018
    except (ImportError, AttributeError) as exc:
        return f"processing pipeline not available yet (app.processing.pipeline): {exc}"
    return None


def _synthetic_file() -> bytes:
    from app.processing.synthetic import passage_file_bytes, simulate_passage

    passage = simulate_passage("X2", 40.0, seed=3)
    return passage_file_bytes(passage, fmt="csv", gz=True, metadata={"crossing": CODE})


def test_one_command_run_upload_to_done(tmp_path):
    data_dir = tmp_path / "crossmon-data"
    with serve(data_dir, workers=1) as (base, _proc):
        out = cli(
            "crossings",
            "add",
            CODE,
            "--name",
            "Hornsby",
            "--design",
            "EV-60E",
            "--pad",
            "soft",
            "--direction",
            "facing",
            "--data-dir",
            str(data_dir),
        )
        assert CODE in out
        key = (
            cli("keys", "create", "--name", "gw-1", "--crossing", CODE, "--data-dir", str(data_dir))
            .strip()
            .splitlines()[-1]
        )
        assert key.startswith("cmk_")
        # Reads need a viewer; the gateway key reads nothing (issue 6). A viewer from the CLI.
        cli(
            "user",
            "create",
            "ops",
            "--role",
            "viewer",
            "--data-dir",
            str(data_dir),
            env={"CROSSMON_NEW_PASSWORD": "ops-password-1"},
        )
        viewer = cli("user", "token", "ops", "--data-dir", str(data_dir)).strip().splitlines()[-1]
        assert viewer.startswith("cms_")
        data = _synthetic_file()
        with httpx.Client(base_url=base, timeout=30) as c:
            r = c.post(
                f"/api/v1/crossings/{CODE}/passages",
                content=data,
                headers={"Authorization": f"Bearer {key}", "Content-Type": "application/gzip"},
            )
            assert r.status_code == 202, r.text
            status_url = r.json()["status_url"]
            assert c.get(status_url, headers={"Authorization": f"Bearer {key}"}).status_code == 403
            c.headers["Authorization"] = f"Bearer {viewer}"
            assert c.get(status_url).json()["status"] in ("queued", "processing", "done")

            missing = _pipeline_missing()
            if missing:
                pytest.skip(missing)
            deadline = time.monotonic() + 120
            while True:
                body = c.get(status_url).json()
                if body["status"] in ("done", "rejected", "failed") or time.monotonic() > deadline:
                    break
                time.sleep(0.25)
            assert body["status"] == "done", body
            result = body["result"]
            assert result["status"] == "ok"
            assert result["max_disp_mm"] is not None and result["max_disp_mm"] > 0
            assert result["axle_count"] == len(result["axles"]) > 0
            assert result["bogies"]
            assert body["algorithm_version"] == result["algorithm_version"]
            metrics = c.get("/metrics").text
            assert 'crossmon_jobs{status="done"} 1' in metrics
            disp = c.get(f"{status_url}/displacement", params={"step": 20})
            assert disp.status_code == 200
            assert max(disp.json()["disp_mm"]) > 0
