"""Labelling reference passages in the browser: the passage page's form and "Remove reference"
button, the crossing page's References section and its reprocess button (SQLite).

The passages are synthetic trains (``app.processing.synthetic``) uploaded through the API and
given a stored result directly (no worker): the forms call the API's handlers, which read the
raw files, so the files must be real; the indicators need not be.
"""

from __future__ import annotations

import datetime as dt
import html
import re
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.config import Settings
from app.db import users as users_repo
from app.db.auth_models import AuditEvent
from app.db.models import Job, Passage, PassageResult
from app.db.session import upgrade_to_head
from app.main import create_app
from tests.api.helpers import ADMIN, ADMIN_TOKEN, one_bogie_csv, synthetic_npz

CODE = "HOR-22A"
PASSWORD = "a-long-password-1"
X2_SPEED = 42.0


@dataclass
class Site:
    client: TestClient
    x2: int  # passage id: an X2 train, result speed "estimated"
    x2_b: int  # a second X2 train
    one_bogie: int  # a valid file that cannot be a reference
    x31_meta: int  # an X31 train whose file has speed_mps metadata (38.0)

    def login(self, username: str) -> str:
        """Sign in through the login form (cookie session); the session's CSRF token."""
        c = self.client
        c.cookies.clear()
        page = c.get("/login")
        token = re.search(r'name="csrf_token" value="([^"]+)"', page.text).group(1)
        r = c.post(
            "/login",
            data={"username": username, "password": PASSWORD, "csrf_token": token},
            follow_redirects=False,
        )
        assert r.status_code == 303, r.text
        return c.get("/session/csrf").json()["csrf_token"]

    def set_result_speed(self, pid: int, speed: float | None, source: str | None) -> None:
        with self.client.app.state.session_factory() as s:  # type: ignore[attr-defined]
            r = s.scalar(select(PassageResult).where(PassageResult.passage_id == pid))
            r.speed_mps, r.speed_source = speed, source
            s.commit()

    def references(self, **params: str) -> list[dict]:
        r = self.client.get(f"/api/v1/crossings/{CODE}/references", params=params, headers=ADMIN)
        assert r.status_code == 200, r.text
        return r.json()

    def audit(self, action: str) -> list[AuditEvent]:
        with self.client.app.state.session_factory() as s:  # type: ignore[attr-defined]
            return list(s.scalars(select(AuditEvent).where(AuditEvent.action == action)))


def _store_result(client: TestClient, pid: int, speed: float, source: str) -> None:
    """What the worker would leave: the passage done, a current result."""
    with client.app.state.session_factory() as s:  # type: ignore[attr-defined]
        p = s.get(Passage, pid)
        p.status = "done"
        s.add(
            PassageResult(
                passage_id=pid,
                algorithm_version="test",
                is_current=True,
                status="ok",
                fs_hz=20000.0,
                duration_s=4.0,
                peak_acc_g=12.0,
                speed_mps=speed,
                speed_source=source,
                train_type="X2/X31",
                similarity=0.9,
                max_disp_mm=1.2,
                band_rms_mm=0.03,
                cutoff_hz=0.8,
                axle_count=8,
                bogie_count=4,
            )
        )
        s.commit()


@pytest.fixture(scope="module")
def files() -> dict[str, bytes]:
    return {
        "x2": synthetic_npz("X2", X2_SPEED, 1),
        "x2_b": synthetic_npz("X2", 47.0, 4),
        "one_bogie": one_bogie_csv(),
        "x31_meta": synthetic_npz("X31", 38.0, 5, {"speed_mps": "38.0"}),
    }


@pytest.fixture
def site(tmp_path, files) -> Iterator[Site]:
    url = f"sqlite:///{tmp_path / 'crossmon.db'}"
    upgrade_to_head(url)
    settings = Settings(
        data_dir=tmp_path / "data", database_url=url, admin_token=ADMIN_TOKEN, cookie_secure=False
    )  # the test client talks plain http
    with TestClient(create_app(settings)) as c:
        assert c.post("/api/v1/crossings", json={"code": CODE}, headers=ADMIN).status_code == 201
        ids = {}
        for minute, (name, data) in enumerate(files.items()):
            r = c.post(
                f"/api/v1/crossings/{CODE}/passages",
                content=data,
                params={"recorded_at": f"2024-05-01T12:{minute:02d}:00Z"},
                headers={**ADMIN, "Content-Type": "application/octet-stream"},
            )
            assert r.status_code == 202, r.text
            ids[name] = r.json()["passage_id"]
            _store_result(c, ids[name], 40.3, "estimated")
        with c.app.state.session_factory() as s:  # type: ignore[attr-defined]
            for role in ("viewer", "engineer", "admin"):
                users_repo.create_user(s, f"{role}1", PASSWORD, role)
            s.commit()
        yield Site(c, ids["x2"], ids["x2_b"], ids["one_bogie"], ids["x31_meta"])


def _label(site: Site, pid: int, csrf: str | None, **form: str):
    data = {"train_type": "X2", "speed_mps": str(X2_SPEED), **form}
    if csrf is not None:
        data["csrf_token"] = csrf
    return site.client.post(f"/passages/{pid}/reference", data=data, follow_redirects=False)


def _flash(page: str) -> str:
    m = re.search(r'<div class="flash flash-(ok|error)"[^>]*>(.*?)</div>', page, re.S)
    assert m, "no message on the page"
    return m.group(1) + ": " + html.unescape(re.sub(r"<[^>]+>", "", m.group(2)))


def _follow(site: Site, r) -> str:
    assert r.status_code == 303, r.text
    page = site.client.get(r.headers["location"].split("#")[0])
    assert page.status_code == 200
    return page.text


def test_engineer_labels_on_passage_page_and_sees_it_on_crossing_page(site: Site) -> None:
    csrf = site.login("engineer1")
    page = site.client.get(f"/passages/{site.x2}").text
    form = re.search(
        rf'<form method="post" action="/passages/{site.x2}/reference".*?</form>', page, re.S
    )
    assert form, "no labelling form for an engineer"
    assert f'name="csrf_token" value="{csrf}"' in form.group(0)
    # The stored speed is only estimated: no prefill, the field is required.
    speed = re.search(r'<input type="number" name="speed_mps"[^>]*>', form.group(0)).group(0)
    assert "required" in speed and "value=" not in speed

    r = _label(site, site.x2, csrf, train_type="X2", speed_mps="42")
    assert r.headers["location"] == f"/passages/{site.x2}#reference"
    page = _follow(site, r)
    assert _flash(page).startswith(f"ok: Passage {site.x2} is now reference")
    assert "Remove reference" in page and f'action="/passages/{site.x2}/reference"' not in page
    # Shown once: a reload has no message.
    assert "flash" not in site.client.get(f"/passages/{site.x2}").text

    (ref,) = site.references()
    assert (ref["passage_id"], ref["train_type"], ref["train_class"]) == (site.x2, "X2", "X2/X31")
    assert (ref["speed_mps"], ref["speed_source"]) == (42.0, "label")
    assert ref["labelled_by"] == "user:engineer1"
    # Audited by the API's code path, as from the API.
    (event,) = site.audit("reference.label")
    assert (event.actor, event.target) == ("user:engineer1", f"reference:{ref['id']}")
    assert event.details["passage_id"] == site.x2 and event.details["crossing"] == CODE

    crossing = site.client.get(f"/crossings/{CODE}").text
    section = re.search(r'<section class="panel" id="references">.*?</section>', crossing, re.S)
    assert section, "no References section"
    rows = re.findall(r"<tr>\s*<td>(\d+)</td>(.*?)</tr>", section.group(0), re.S)
    assert [int(i) for i, _ in rows] == [ref["id"]]
    row = rows[0][1]
    assert f'href="/passages/{site.x2}#reference"' in row
    for text in ("<strong>X2</strong>", "X2/X31", "42.0", "engineer1"):
        assert text in row, text
    assert ":reprocess" in section.group(0)
    assert 'action="/crossings/HOR-22A/reprocess"' in section.group(0)

    # Remove it again from the passage page: deactivated, audited, gone from the section.
    r = site.client.post(
        f"/passages/{site.x2}/reference/remove",
        data={"csrf_token": csrf, "reference_id": str(ref["id"])},
        follow_redirects=False,
    )
    assert _flash(_follow(site, r)).startswith(f"ok: Reference {ref['id']} removed")
    assert site.references() == []
    (gone,) = site.references(include_inactive="true")
    assert gone["deactivated_by"] == "user:engineer1"
    assert [e.target for e in site.audit("reference.deactivate")] == [f"reference:{ref['id']}"]
    assert "No labelled references yet" in site.client.get(f"/crossings/{CODE}").text
    # The form is back.
    assert f'action="/passages/{site.x2}/reference"' in site.client.get(f"/passages/{site.x2}").text


@pytest.mark.parametrize(
    ("source", "prefilled"), [("given", True), ("identified", True), ("estimated", False)]
)
def test_speed_prefilled_only_from_a_known_speed(site: Site, source: str, prefilled: bool) -> None:
    site.set_result_speed(site.x2, 43.217, source)
    site.login("admin1")  # admins label too
    page = site.client.get(f"/passages/{site.x2}").text
    speed = re.search(r'<input type="number" name="speed_mps"[^>]*>', page).group(0)
    assert ('value="43.22"' in speed) is prefilled
    assert ("required" in speed) is not prefilled


def test_empty_speed_takes_the_files_metadata(site: Site) -> None:
    csrf = site.login("engineer1")
    page = site.client.get(f"/passages/{site.x31_meta}").text
    speed = re.search(r'<input type="number" name="speed_mps"[^>]*>', page).group(0)
    assert "required" not in speed and 'placeholder="38.0"' in speed
    assert "the speed in the file's metadata (38.0 m/s) is used" in html.unescape(page)
    page = _follow(site, _label(site, site.x31_meta, csrf, train_type="X31", speed_mps=""))
    assert "at 38.0 m/s" in _flash(page) and "from the file's metadata" in html.unescape(page)
    (ref,) = site.references()
    assert (ref["train_type"], ref["speed_mps"], ref["speed_source"]) == ("X31", 38.0, "file")


def test_viewer_sees_the_label_read_only_and_is_refused(site: Site) -> None:
    viewer_csrf = site.login("viewer1")
    page = site.client.get(f"/passages/{site.x2}").text
    assert '<form method="post" action="/passages/' not in page
    assert "Reference for train identification" not in page  # nothing to show yet
    r = _label(site, site.x2, viewer_csrf)
    assert r.status_code == 403 and r.json()["code"] == "insufficient_role"
    r = site.client.post(
        f"/crossings/{CODE}/reprocess",
        data={"csrf_token": viewer_csrf, "confirm": "yes"},
        follow_redirects=False,
    )
    assert r.status_code == 403
    assert site.references() == [] and site.audit("reference.label") == []

    csrf = site.login("engineer1")
    assert _label(site, site.x2, csrf).status_code == 303
    (ref,) = site.references()
    viewer_csrf = site.login("viewer1")
    page = site.client.get(f"/passages/{site.x2}").text
    assert "Reference for train identification" in page and "<strong>X2</strong>" in page
    assert "Remove reference" not in page
    assert '<form method="post" action="/passages/' not in page
    r = site.client.post(
        f"/passages/{site.x2}/reference/remove",
        data={"csrf_token": viewer_csrf, "reference_id": str(ref["id"])},
        follow_redirects=False,
    )
    assert r.status_code == 403
    crossing = site.client.get(f"/crossings/{CODE}").text
    assert f'href="/passages/{site.x2}#reference"' in crossing
    assert "/reprocess" not in crossing  # no button for a viewer
    assert [x["active"] for x in site.references()] == [True]


def test_anonymous_and_gateway_refused(site: Site) -> None:
    site.client.cookies.clear()
    r = _label(site, site.x2, None)
    assert r.status_code == 401  # like the alert forms: no redirect for a POST
    key = site.client.post(
        "/api/v1/keys", json={"name": "gw", "crossings": [CODE]}, headers=ADMIN
    ).json()["key"]
    r = site.client.post(
        f"/passages/{site.x2}/reference",
        data={"train_type": "X2"},
        headers={"Authorization": f"Bearer {key}"},
        follow_redirects=False,
    )
    assert r.status_code == 403 and r.json()["code"] == "gateway_key_forbidden"
    assert site.references() == []


def test_missing_or_wrong_csrf_refused(site: Site) -> None:
    csrf = site.login("engineer1")
    for token in (None, "", "x" + csrf[1:]):
        r = _label(site, site.x2, token)
        assert r.status_code == 403, (token, r.text)
        assert r.json()["code"] == "csrf_failed"
    r = site.client.post(
        f"/crossings/{CODE}/reprocess", data={"confirm": "yes"}, follow_redirects=False
    )
    assert r.status_code == 403 and r.json()["code"] == "csrf_failed"
    assert site.references() == [] and site.audit("reference.label") == []
    assert site.audit("reprocess") == []


def test_wrong_input_shows_the_problem_detail(site: Site) -> None:
    csrf = site.login("engineer1")
    cases = [
        # (form, expected text in the message); the API's detail where the API refuses.
        ({"speed_mps": ""}, "the train's known speed is needed"),  # estimated, no metadata
        ({"speed_mps": "fast"}, "Speed: not a number of m/s: 'fast'"),
        ({"speed_mps": "1000"}, "Speed: Input should be less than or equal to"),  # the API's
        ({"train_type": "", "train_type_other": " "}, "Train type: choose one"),
        (
            {"train_type": "other", "train_type_other": "<b>X9</b>"},
            "Train type: use letters, digits, space",
        ),
    ]
    for form, expected in cases:
        page = _follow(site, _label(site, site.x2, csrf, **form))
        assert expected in _flash(page), (form, _flash(page))
        assert _flash(page).startswith("error: Not done:")
        assert "<b>X9</b>" not in page  # escaped, never markup
        # The form is still there to correct the input.
        assert f'action="/passages/{site.x2}/reference"' in page
    # What was typed is shown again, to be corrected (escaped).
    page = _follow(
        site,
        _label(
            site,
            site.x2,
            csrf,
            train_type="other",
            speed_mps="41.5",
            train_type_other="<b>X9</b>",
            train_subtype="long",
        ),
    )
    assert '<option value="other" selected>' in page
    assert (
        'name="train_type_other" maxlength="64" placeholder="e.g. X2/X31" class="mid" '
        'value="&lt;b&gt;X9&lt;/b&gt;"' in page
    )
    assert 'value="long"' in page and 'value="41.5"' in page
    # ... once: the next visit shows the empty form.
    page = site.client.get(f"/passages/{site.x2}").text
    assert 'value="41.5"' not in page and '<option value="other" selected>' not in page
    page = _follow(site, _label(site, site.one_bogie, csrf))
    assert f"passage {site.one_bogie} cannot serve as a reference" in _flash(page)
    assert site.references() == [] and site.audit("reference.label") == []

    # Refusals of the repository's rules: already labelled, a label in two classes.
    # (A chosen type wins over text left in the other field.)
    assert _label(site, site.x2, csrf, train_type_other="X9").status_code == 303
    assert [x["train_type"] for x in site.references()] == ["X2"]
    page = _follow(site, _label(site, site.x2, csrf))
    assert "is already reference" in _flash(page)
    page = _follow(
        site,
        _label(site, site.x2_b, csrf, train_type="freight", train_subtype="X2", speed_mps="47"),
    )
    assert "'X2' is already a reference of class 'X2/X31'" in _flash(page)
    assert len(site.references()) == 1 and len(site.audit("reference.label")) == 1
    # A label of another passage cannot be removed from this page.
    ref_id = site.references()[0]["id"]
    r = site.client.post(
        f"/passages/{site.x2_b}/reference/remove",
        data={"csrf_token": csrf, "reference_id": str(ref_id)},
        follow_redirects=False,
    )
    assert f"Reference {ref_id} is not a label of passage {site.x2_b}" in _flash(_follow(site, r))
    assert [x["active"] for x in site.references()] == [True]


def test_reprocess_button_needs_the_confirmation(site: Site) -> None:
    csrf = site.login("engineer1")

    def jobs() -> int:
        with site.client.app.state.session_factory() as s:  # type: ignore[attr-defined]
            return s.scalar(select(func.count(Job.id))) or 0

    def finish_jobs() -> None:  # the uploads' jobs: as if the worker had run them
        with site.client.app.state.session_factory() as s:  # type: ignore[attr-defined]
            for j in s.scalars(select(Job)):
                j.status = "done"
                j.finished_at = dt.datetime.now(dt.UTC)
            s.commit()

    finish_jobs()
    before = jobs()
    r = site.client.post(
        f"/crossings/{CODE}/reprocess", data={"csrf_token": csrf}, follow_redirects=False
    )
    assert r.headers["location"] == f"/crossings/{CODE}#references"
    assert _flash(_follow(site, r)).startswith("error: Not done: Nothing queued")
    assert jobs() == before and site.audit("reprocess") == []
    r = site.client.post(
        f"/crossings/{CODE}/reprocess",
        data={"csrf_token": csrf, "confirm": "yes"},
        follow_redirects=False,
    )
    assert _flash(_follow(site, r)).startswith(f"ok: 4 passages of {CODE} queued")
    assert jobs() == before + 4
    (event,) = site.audit("reprocess")
    assert (event.actor, event.target) == ("user:engineer1", CODE)
    assert (
        site.client.post(
            "/crossings/NOPE-1/reprocess", data={"csrf_token": csrf, "confirm": "yes"}
        ).status_code
        == 404
    )
