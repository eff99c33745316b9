"""Schemathesis' object-level authorisation check across several identities (issue 6).

Schemathesis (>= 4.32) runs its engine in process against the ASGI app, with five identities
from a Web Fuzzing Commons auth document: engineer, gateway_a (key scoped to HOR-22A),
gateway_b (scoped to STE-21B), viewer, admin. Each operation is sent as the first identity
that the API admits (escalating on 401/403 in document order). Checks: ``not_a_server_error``,
``response_schema_conformance``, ``ignored_auth`` and ``object_level_authorization``.

``object_level_authorization`` takes a successful GET of an object whose id the same
identity created earlier (a pool value from its POST, or the POST→GET OpenAPI link in the
stateful phase) and replays it as every other *peer*; a peer that gets the same object
(while an anonymous caller does not, and the peer cannot list it) is a violation. Peers are
engineer, gateway_a and gateway_b: the identities whose objects others must not read.
Viewers and admins read every passage and crossing by design (README "Security"), so they
are identities but not peers. Here an engineer's uploads are read back by the engineer and
probed as both gateway keys, which must be refused.

What schemathesis cannot probe: objects created by a gateway key (a key reads nothing, so
there is no owner read to replay) and writes (a write is never replayed as another
identity). Those are covered by tests/security/test_access.py (a key reads nothing, nor a
passage id of its own crossing or another) and the authorisation table test (a key may not
upload to an unscoped crossing).

Valid example files: the upload bodies of the schema given to schemathesis generate real
passage files (text/csv) and tar archives of them (application/x-tar), so uploads succeed
and create objects; the other content types stay random bytes (422, never 5xx).

The run is checked for effect, not only for silence: the probes schemathesis sent are
recorded, and a control run against an app whose read policy lets gateway keys read must be
reported as an object-level authorisation violation. SQLite; about 30 s on this machine.
"""

from __future__ import annotations

import copy
import datetime as dt
import io
import json
import tarfile
from collections import Counter
from dataclasses import dataclass, field

import pytest
import schemathesis
from fastapi import Request
from fastapi.testclient import TestClient
from hypothesis import strategies as st
from schemathesis.config import SchemathesisConfig
from schemathesis.engine import events, from_schema
from schemathesis.specs.openapi import object_authorization

from app.api.principals import current_principal, require_viewer_for_reads
from app.api.problems import ProblemError
from app.db import users as users_repo
from app.db.session import upgrade_to_head
from app.main import create_app
from tests.api.helpers import ADMIN, passage_csv
from tests.security.conftest import PASSWORD, SCOPED, UNSCOPED, security_settings

IDENTITIES = ("engineer", "gateway_a", "gateway_b", "viewer", "admin")  # escalation order
PEERS = ("engineer", "gateway_a", "gateway_b")
CHECKS = (
    "not_a_server_error",
    "response_schema_conformance",
    "ignored_auth",
    "object_level_authorization",
)
PASSAGE = "GET /api/v1/passages/{passage_id}"
# Operations left out of the multi-identity run: fuzzing them disables the engineer, changes
# its role or password, or revokes the gateway keys in the middle of the run, after which
# every identity-based answer is meaningless. They are fuzzed with the admin token in
# tests/api/test_openapi_fuzz.py and tests/security/test_openapi_auth.py.
SELF_SABOTAGE = ("PATCH /api/v1/users/{username}", "POST /api/v1/keys/{key_id}:revoke")
# A crash this run finds outside access control, reported to the owner of the references API
# (ReferenceCreate.speed_mps accepts 5e-324 m/s; app.processing.identification then computes
# an infinite window length). Until it is fixed the test ends as xfail after every access
# control assertion has passed; any other unhandled exception fails it.
KNOWN_CRASH = ("OverflowError: cannot convert float infinity to integer", "/references")


def _tar(seeds: list[int]) -> str:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tf:
        for seed in seeds:
            data = passage_csv(seed=seed)
            info = tarfile.TarInfo(f"passage-{seed}.csv")
            info.size, info.mtime = len(data), 1_700_000_000
            tf.addfile(info, io.BytesIO(data))
    return buf.getvalue().decode("ascii")  # ustar of ASCII files: text schemathesis can send


schemathesis.openapi.format(
    "crossmon-passage-csv", st.integers(0, 2**31).map(lambda s: passage_csv(seed=s).decode())
)


@schemathesis.serializer("application/x-tar")
def _raw_body(_ctx, value):  # type: ignore[no-untyped-def]
    """Send the generated archive as it is (coverage values of other types as their JSON).

    Registered for the whole test session: the other schemathesis tests' random binary
    bodies for application/x-tar (schemathesis' ``Binary``, raw bytes in ``.data``) go out
    unchanged too.
    """
    if value is None:
        return None
    data = getattr(value, "data", value)
    if isinstance(data, bytes | bytearray):
        return bytes(data)
    return data.encode() if isinstance(data, str) else json.dumps(data).encode()


schemathesis.openapi.format(
    "crossmon-passage-tar",
    st.lists(st.integers(0, 2**31), min_size=1, max_size=2, unique=True).map(_tar),
)


def _spec_with_example_files(app) -> dict:
    """The app's OpenAPI document whose upload bodies are valid files.

    Single uploads send generated passage files (text/csv), batches tar archives of them;
    the files state their sample rate, so the optional ``fs_hz`` override is left out. The
    other content types of these two operations (random bytes, refused with 422) are fuzzed
    against the unmodified document in tests/api/test_openapi_fuzz.py.
    """
    spec = copy.deepcopy(app.openapi())
    for path, media_type, fmt in (
        ("/api/v1/crossings/{code}/passages", "text/csv", "crossmon-passage-csv"),
        ("/api/v1/crossings/{code}/passages:batch", "application/x-tar", "crossmon-passage-tar"),
    ):
        operation = spec["paths"][path]["post"]
        operation["requestBody"]["content"] = {
            media_type: {"schema": {"type": "string", "format": fmt}}
        }
        operation["parameters"] = [p for p in operation["parameters"] if p["name"] != "fs_hz"]
    return spec


def _identities(app) -> dict[str, str]:
    """Bearer tokens: two gateway keys on different crossings and one API token per role."""
    tokens: dict[str, str] = {}
    with TestClient(app) as c:
        for code in (SCOPED, UNSCOPED):
            r = c.post("/api/v1/crossings", json={"code": code}, headers=ADMIN)
            assert r.status_code == 201, r.text
        for name, code in (("gateway_a", SCOPED), ("gateway_b", UNSCOPED)):
            r = c.post("/api/v1/keys", json={"name": name, "crossings": [code]}, headers=ADMIN)
            tokens[name] = r.json()["key"]
    with app.state.session_factory() as s:
        for role in ("viewer", "engineer", "admin"):
            user = users_repo.create_user(s, role, PASSWORD, role)
            _row, tokens[role] = users_repo.open_session(
                s, user, kind="api", lifetime=dt.timedelta(hours=2)
            )
        s.commit()
    return tokens


@dataclass
class Run:
    failures: list[tuple[str, str, str]] = field(default_factory=list)  # check, operation, title
    probes: Counter = field(default_factory=Counter)  # (operation, peer, status) of OLA probes
    statuses: Counter = field(default_factory=Counter)  # (operation, status) of every request
    errors: list[str] = field(default_factory=list)


def run_schemathesis(
    app,
    tmp_path,
    monkeypatch,
    *,
    max_examples: int,
    include: str | None = None,
    phases: tuple[str, ...] = ("examples", "coverage", "fuzzing", "stateful"),
    seed: int = 6,
) -> Run:
    tokens = _identities(app)
    wfc = tmp_path / "identities.json"
    wfc.write_text(
        json.dumps(
            {
                "auth": [
                    {
                        "name": n,
                        "fixedHeaders": [{"name": "Authorization", "value": f"Bearer {tokens[n]}"}],
                    }
                    for n in IDENTITIES
                ]
            }
        )
    )
    config = SchemathesisConfig.from_dict(
        {
            "seed": seed,  # reproducible; seeds 1-3 probe passages the same way
            "cache": {"enabled": False},  # no .schemathesis/ directory in the working tree
            # Every operation is sent as the engineer (pinned, so that the probes of
            # ignored_auth never move an operation to another identity); the other identities
            # are loaded for the peer probes of object_level_authorization.
            "auth": {"wfc": {"path": str(wfc), "user": "engineer", "peers": list(PEERS)}},
            "generation": {"max-examples": max_examples},
            "phases": {
                name: {"enabled": name in phases}
                for name in ("examples", "coverage", "fuzzing", "stateful")
            },
            "checks": {"enabled": False, **{name: {"enabled": True} for name in CHECKS}},
        }
    )
    schema = schemathesis.openapi.from_dict(_spec_with_example_files(app), config=config)
    schema.app = app  # requests go to the ASGI app in process
    schema.location = "/openapi.json"
    if include:
        schema = schema.include(path_regex=include)
    schema = schema.exclude(
        func=lambda ctx: f"{ctx.operation.method.upper()} {ctx.operation.path}" in SELF_SABOTAGE
    )

    run = Run()
    send_probe = object_authorization.send_probe

    def recording_probe(ctx, case, probe):  # type: ignore[no-untyped-def]
        response = send_probe(ctx, case, probe)
        run.probes[(case.operation.label, probe.auth_identity, response.status_code)] += 1
        return response

    monkeypatch.setattr(object_authorization, "send_probe", recording_probe)
    for event in from_schema(schema).execute():
        if isinstance(event, events.ScenarioFinished):
            recorder = event.recorder
            for case_id, interaction in recorder.interactions.items():
                node = recorder.cases.get(case_id)
                if node is not None and interaction.response is not None:
                    run.statuses[
                        (node.value.operation.label, interaction.response.status_code)
                    ] += 1
            for checks in recorder.checks.values():
                for check in checks:
                    if check.status != "success" and check.failure_info is not None:
                        failure = check.failure_info.failure
                        run.failures.append((check.name, failure.operation, failure.title))
        elif isinstance(event, events.NonFatalError | events.FatalError):
            run.errors.append(str(event.info))
    return run


def _app(tmp_path, **overrides):
    url = f"sqlite:///{tmp_path / 'crossmon.db'}"
    upgrade_to_head(url)
    return create_app(security_settings(url, tmp_path, **overrides))


def test_schemathesis_object_level_authorisation(tmp_path, monkeypatch) -> None:
    run = run_schemathesis(_app(tmp_path), tmp_path, monkeypatch, max_examples=5)
    # Unhandled exceptions in the app (a 5xx the ASGI transport raises instead of answering).
    known = [e for e in run.errors if e.startswith(KNOWN_CRASH[0]) and KNOWN_CRASH[1] in e]
    assert [e for e in run.errors if e not in known] == []
    assert run.failures == [], Counter(run.failures).most_common(20)
    assert not any(status >= 500 for (_op, status) in run.statuses)
    # The example files worked: single and batch uploads created passages.
    uploads = {op for (op, status) in run.statuses if status in (200, 202)}
    assert {
        "POST /api/v1/crossings/{code}/passages",
        "POST /api/v1/crossings/{code}/passages:batch",
    } <= uploads, run.statuses
    # The check did probe: an engineer's passage, read back by the engineer (status, raw file
    # or displacement), was requested as both gateway keys and refused (403).
    passage_probes = {(peer, status) for (op, peer, status) in run.probes if op.startswith(PASSAGE)}
    assert {("gateway_a", 403), ("gateway_b", 403)} <= passage_probes, run.probes
    assert all(
        status in (401, 403)
        for (_op, peer, status) in run.probes
        if peer in ("gateway_a", "gateway_b")
    ), run.probes
    if known:
        pytest.xfail(
            f"known server error, not access control: {known[0].splitlines()[0]} on "
            "POST /api/v1/crossings/{code}/references with speed_mps=5e-324"
        )


def test_the_check_reports_a_gateway_key_that_may_read(tmp_path, monkeypatch) -> None:
    """Control: the same run against an app whose read policy admits gateway keys."""
    app = _app(tmp_path)

    async def reads_for_any_credentials(request: Request) -> None:
        if await current_principal(request) is None and request.method == "GET":
            raise ProblemError(401, "not_authenticated", "sign in")

    app.dependency_overrides[require_viewer_for_reads] = reads_for_any_credentials
    # Passages and the crossing list (where the uploads take their crossing codes from).
    run = run_schemathesis(
        app,
        tmp_path,
        monkeypatch,
        max_examples=5,
        include=r"passages|/api/v1/crossings$",
        phases=("fuzzing", "stateful"),
    )
    violations = {
        op for (check, op, _title) in run.failures if check == "object_level_authorization"
    }
    assert any(op.startswith(PASSAGE) for op in violations), run.failures
    # ... and by the gateway keys: they got the engineer's passage.
    assert any(
        peer in ("gateway_a", "gateway_b") and status == 200
        for (op, peer, status) in run.probes
        if op.startswith(PASSAGE)
    ), run.probes


def test_upload_links_name_existing_operations(tmp_path) -> None:
    """The OpenAPI links the stateful phase follows (upload -> reads of the passage)."""
    spec = _app(tmp_path).openapi()
    ids = {op["operationId"] for ops in spec["paths"].values() for op in ops.values()}
    responses = spec["paths"]["/api/v1/crossings/{code}/passages"]["post"]["responses"]
    for status in ("200", "202"):
        links = responses[status]["links"]
        assert {link["operationId"] for link in links.values()} <= ids
        assert len(links) == 3
