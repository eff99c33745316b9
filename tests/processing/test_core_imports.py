"""The core's tests run without any database, web or worker import (issue 2 acceptance).

import-linter proves it for the source (``app.processing`` and ``app.monitoring`` import no
database or web module); this proves it for the tests: the root conftest and every test module
of tests/processing and tests/monitoring are imported in a fresh interpreter, and none of the
forbidden packages may be loaded afterwards.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
FORBIDDEN = (
    "sqlalchemy",
    "alembic",
    "psycopg",
    "fastapi",
    "starlette",
    "uvicorn",
    "httpx",
    "app.db",
    "app.api",
    "app.web",
    "app.main",
    "worker",
)

_SCRIPT = """
import importlib.util, sys
from pathlib import Path
tests = Path(sys.argv[1])
files = [tests / "conftest.py"]
for sub in ("processing", "monitoring"):
    files += sorted((tests / sub).glob("test_*.py"))
for i, f in enumerate(files):
    spec = importlib.util.spec_from_file_location(f"_core_test_{i}", f)
    spec.loader.exec_module(importlib.util.module_from_spec(spec))
forbidden = tuple(sys.argv[2:])
print("\\n".join(sorted(m for m in sys.modules if m.split(".")[0] in forbidden
                        or any(m == p or m.startswith(p + ".") for p in forbidden))))
"""


def test_core_tests_import_no_database_web_or_worker_module() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(TESTS), *FORBIDDEN],
        capture_output=True,
        text=True,
        check=True,
        cwd=TESTS.parent,
    )
    assert out.stdout.strip() == "", f"imported by the core's tests: {out.stdout.split()}"
