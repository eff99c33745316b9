"""The service CLI commands in-process: crossings add/list, keys create/list/revoke,
import (direct, resumable by hash), on SQLite and PostgreSQL via CROSSMON_DATABASE_URL."""

from __future__ import annotations

import hashlib

import pytest
from sqlalchemy import func, select

from app.cli import main
from app.db.models import Crossing, GatewayKey, Job, Passage
from app.db.session import make_engine, make_session_factory
from app.storage import FilesystemStore
from tests.api.helpers import gz, passage_csv


@pytest.fixture
def env(database_url, tmp_path, monkeypatch):
    monkeypatch.setenv("CROSSMON_DATABASE_URL", database_url)
    monkeypatch.delenv("CROSSMON_DATA_DIR", raising=False)
    data_dir = tmp_path / "data"
    engine = make_engine(database_url)
    yield data_dir, make_session_factory(engine)
    engine.dispose()


def test_crossings_and_keys_commands(env, capsys):
    data_dir, factory = env
    dd = ["--data-dir", str(data_dir)]
    assert (
        main(
            [
                "crossings",
                "add",
                "HOR-22A",
                "--name",
                "Hornsby",
                "--design",
                "UIC60",
                "--direction",
                "trailing",
                "--pad",
                "stiff",
                "--radius-m",
                "500",
                "--limit-mm",
                "2.5",
                *dd,
            ]
        )
        == 0
    )
    assert main(["crossings", "add", "HOR-22A", *dd]) == 1  # exists
    assert main(["crossings", "add", "bad/code", *dd]) == 2
    with factory() as s:
        c = s.scalars(select(Crossing)).one()
        assert (c.design, c.direction, c.rail_pad, c.radius_m, c.disp_limit_mm) == (
            "UIC60",
            "trailing",
            "stiff",
            500.0,
            2.5,
        )
    capsys.readouterr()
    assert main(["crossings", "list", *dd]) == 0
    assert "HOR-22A" in capsys.readouterr().out

    assert main(["keys", "create", "--name", "gw", "--crossing", "NOPE", *dd]) == 1
    capsys.readouterr()
    assert main(["keys", "create", "--name", "gw", "--crossing", "HOR-22A", *dd]) == 0
    key = capsys.readouterr().out.strip().splitlines()[-1]
    assert key.startswith("cmk_")
    with factory() as s:
        row = s.scalars(select(GatewayKey)).one()
        assert key.split("_", 2)[2] not in row.key_hash
        assert [c.code for c in row.crossings] == ["HOR-22A"]
    assert main(["keys", "list", *dd]) == 0
    out = capsys.readouterr().out
    assert row.prefix in out and key not in out
    assert main(["keys", "revoke", row.prefix, *dd]) == 0
    with factory() as s:
        assert s.get(GatewayKey, row.id).revoked_at is not None
    assert main(["keys", "revoke", "nope", *dd]) == 1


def test_import_is_resumable_and_reports_refusals(env, tmp_path, capsys):
    data_dir, factory = env
    dd = ["--data-dir", str(data_dir)]
    src = tmp_path / "in"
    (src / "day1").mkdir(parents=True)
    files = {
        "day1/a.csv": passage_csv(seed=1),
        "day1/b.csv.gz": gz(passage_csv(seed=2)),
        "c.csv": passage_csv(seed=3),
        "bad.csv": b"acc_g\n1\n2\n",
        ".hidden.csv": passage_csv(seed=4),
        "notes.md": b"not a passage",
    }
    for name, data in files.items():
        (src / name).write_bytes(data)
    assert main(["crossings", "add", "HOR-22A", *dd]) == 0
    capsys.readouterr()
    assert main(["import", str(src), "--crossing", "HOR-22A", "--no-progress", *dd]) == 1
    cap = capsys.readouterr()
    assert "4 files: 3 imported, 0 already stored, 1 refused" in cap.out
    assert "bad.csv" in cap.err and "missing_fs" in cap.err
    store = FilesystemStore(data_dir / "store")
    for name in ("day1/a.csv", "day1/b.csv.gz", "c.csv"):
        assert store.exists(hashlib.sha256(files[name]).hexdigest())
    # Interrupted and run again: nothing new, nothing parsed twice.
    (src / "d.csv").write_bytes(passage_csv(seed=5))
    assert main(["import", str(src), "--crossing", "HOR-22A", "--no-progress", *dd]) == 1
    assert "5 files: 1 imported, 3 already stored, 1 refused" in capsys.readouterr().out
    with factory() as s:
        assert s.scalar(select(func.count(Passage.id))) == 4
        assert s.scalar(select(func.count(Job.id))) == 4
    assert main(["import", str(src), "--crossing", "NOPE", "--no-progress", *dd]) != 0


def test_import_through_the_api(tmp_path, capsys):
    from tests.api.server import serve

    data_dir = tmp_path / "data"
    src = tmp_path / "in"
    src.mkdir()
    for i in range(3):
        (src / f"p{i}.csv").write_bytes(passage_csv(seed=40 + i))
    (src / "bad.csv").write_bytes(b"acc_g\n1\n")
    with serve(data_dir, workers=0) as (base, _proc):
        # In-process CLI (the subprocess path is covered by tests/e2e): faster.
        assert main(["crossings", "add", "HOR-22A", "--data-dir", str(data_dir)]) == 0
        assert (
            main(
                [
                    "keys",
                    "create",
                    "--name",
                    "gw",
                    "--crossing",
                    "HOR-22A",
                    "--data-dir",
                    str(data_dir),
                ]
            )
            == 0
        )
        key = capsys.readouterr().out.strip().splitlines()[-1]
        args = [
            "import",
            str(src),
            "--crossing",
            "HOR-22A",
            "--url",
            base,
            "--key",
            key,
            "--no-progress",
        ]
        assert main(args) == 1
        assert "4 files: 3 imported, 0 already stored, 1 refused" in capsys.readouterr().out
        assert main(args) == 1
        assert "4 files: 0 imported, 3 already stored, 1 refused" in capsys.readouterr().out
        bad_key = [*args[:-2], "cmk_x_y", "--no-progress"]
        assert main(bad_key) == 2
        assert "401" in capsys.readouterr().err
