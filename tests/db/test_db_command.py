"""``crossmon db upgrade|current`` on a fresh SQLite data directory."""

from __future__ import annotations

from app.cli import main


def test_db_upgrade_and_current(tmp_path, monkeypatch, capsys):
    # The command exports its options as CROSSMON_* variables: let monkeypatch restore them.
    monkeypatch.setenv("CROSSMON_DATA_DIR", str(tmp_path))
    monkeypatch.delenv("CROSSMON_DATABASE_URL", raising=False)
    assert main(["db", "current", "--data-dir", str(tmp_path)]) == 0
    assert "revision none (behind" in capsys.readouterr().out
    assert main(["db", "upgrade", "--data-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "(at head)" in out and str(tmp_path / "crossmon.db") in out
    assert (tmp_path / "crossmon.db").exists()


def test_db_unreachable(monkeypatch, capsys):
    monkeypatch.setenv("CROSSMON_DATABASE_URL", "postgresql://u:secret@127.0.0.1:1/x")
    assert main(["db", "current", "--database-url", "postgresql://u:secret@127.0.0.1:1/x"]) == 1
    err = capsys.readouterr().err
    assert "cannot reach" in err and "secret" not in err
