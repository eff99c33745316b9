"""The dashboard in a real browser: Playwright driving Debian's Chromium against `crossmon serve`.

One server (API + one worker process, SQLite) for the module. Two crossings of stored results
are inserted directly; one passage is uploaded through the upload page and analysed by the real
worker. Every page must load without console errors, draw its plotly figures with data and
axis titles carrying units, and look sane at 1366x768 and on a tablet (768x1024).
Screenshots go to ``$CROSSMON_SCREENSHOT_DIR`` (default ``build/screenshots``).
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.api.server import serve

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
ADMIN_TOKEN = "e2e-admin-token"
USER, PASSWORD = "e2e", "e2e-password-1"  # an engineer, created through the users API
LOGIN: dict = {}  # the signed-in browser state (cookies), shared by every Page
SHOTS = Path(os.environ.get("CROSSMON_SCREENSHOT_DIR", "build/screenshots"))

pytestmark = [pytest.mark.browser, pytest.mark.timeout(420)]

if not Path(CHROMIUM).exists():
    pytest.skip(
        f"Chromium not installed at {CHROMIUM} (apt-get install chromium)", allow_module_level=True
    )
playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    import httpx

    from app.db.session import upgrade_to_head
    from tests.web.conftest import populate

    data = tmp_path_factory.mktemp("e2e")
    url = f"sqlite:///{data / 'crossmon.db'}"
    upgrade_to_head(url)
    populate(url)
    env = {"CROSSMON_ADMIN_TOKEN": ADMIN_TOKEN, "CROSSMON_COOKIE_SECURE": "false"}  # plain http
    with serve(
        data, workers=1, env=env, unset_env=("CROSSMON_DATABASE_URL", "CROSSMON_STORE_DIR")
    ) as (base, _proc):
        admin = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
        r = httpx.post(
            base + "/api/v1/keys", json={"name": "e2e", "crossings": ["HOR-22A"]}, headers=admin
        )
        r.raise_for_status()
        key = r.json()["key"]
        r = httpx.post(
            base + "/api/v1/users",
            json={"username": USER, "password": PASSWORD, "role": "engineer"},
            headers=admin,
        )
        r.raise_for_status()
        yield {"base": base, "key": key, "data": data}


@pytest.fixture(scope="module")
def browser(server) -> Iterator[object]:
    """Chromium signed in once through the login page (an anonymous visit to / is sent to
    /login?next=/ and back after signing in); every Page starts with that session cookie."""
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = b.new_page()
        page.goto(server["base"] + "/", wait_until="load")
        assert "/login?next=" in page.url, page.url
        page.fill("input[name=username]", USER)
        page.fill("input[name=password]", PASSWORD)
        page.locator("form.login-form button[type=submit]").click()
        page.wait_for_url(server["base"] + "/", wait_until="load")
        assert USER in page.locator("header .whoami").inner_text()
        LOGIN["state"] = page.context.storage_state()
        page.close()
        yield b
        b.close()


class Page:
    """A page with its console errors collected."""

    def __init__(self, browser, width: int = 1366, height: int = 768) -> None:
        self.page = browser.new_page(
            viewport={"width": width, "height": height}, storage_state=LOGIN.get("state")
        )
        self.errors: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))

    def open(self, url: str) -> None:
        self.page.goto(url, wait_until="load")

    def wait_figures(self, timeout_ms: int = 90_000) -> list[dict]:
        """Wait until every [data-figure] element is a drawn plotly graph; describe them."""
        self.page.wait_for_function(
            """() => { const els = Array.from(document.querySelectorAll('[data-figure]'));
                 return els.length > 0 && els.every(e => e.classList.contains('js-plotly-plot')
                                                        || e.classList.contains('failed')); }""",
            timeout=timeout_ms,
        )
        return self.page.evaluate(
            """() => Array.from(document.querySelectorAll('[data-figure]')).map(e => ({
                 label: e.getAttribute('aria-label'), failed: e.classList.contains('failed'),
                 traces: (e.data || []).length,
                 // plotly's notice when a WebGL trace cannot be drawn (the plot stays empty)
                 noWebgl: /WebGL is not supported/.test(document.body.innerText),
                 points: e._fullData && e._fullData[0] ? e._fullData[0]._length : 0,  // data trace
                 x: e.layout && e.layout.xaxis && e.layout.xaxis.title
                      ? e.layout.xaxis.title.text : '',
                 y: e.layout && e.layout.yaxis && e.layout.yaxis.title
                      ? e.layout.yaxis.title.text : ''}))"""
        )

    def no_horizontal_overflow(self) -> bool:
        return self.page.evaluate(
            "() => document.documentElement.scrollWidth <= window.innerWidth + 1"
        )

    def shot(self, name: str) -> None:
        SHOTS.mkdir(parents=True, exist_ok=True)
        self.page.screenshot(path=str(SHOTS / f"{name}.png"), full_page=True)

    def close(self) -> None:
        self.page.close()


def _check_figures(figs: list[dict]) -> None:
    assert figs, "no figures on the page"
    for f in figs:
        assert not f["failed"], f
        assert not f["noWebgl"], f"a plot needs WebGL, which this browser lacks: {f}"
        assert f["traces"] > 0 and f["points"] > 1, f
        assert "(" in f["x"] and ")" in f["x"], f"x axis without unit: {f}"
        assert "(" in f["y"] and ")" in f["y"], f"y axis without unit: {f}"


def test_overview(server, browser):
    pg = Page(browser)
    pg.open(server["base"] + "/")
    rows = pg.page.locator("#overview-table tbody tr")
    assert rows.count() == 2
    assert pg.page.locator("svg.spark polyline").count() == 2
    # sorting by the robust displacement column puts the larger (HOR-22A) last, then first
    header = pg.page.locator("#overview-table thead th", has_text="Robust max disp")
    header.click()
    assert "STE-21B" in rows.first.inner_text()
    header.click()
    assert "HOR-22A" in rows.first.inner_text()
    assert pg.no_horizontal_overflow()
    pg.shot("overview-1366")
    assert pg.errors == []
    pg.close()


def test_crossing_page(server, browser):
    pg = Page(browser)
    pg.open(server["base"] + "/crossings/HOR-22A")
    figs = pg.wait_figures()
    assert len(figs) == 6
    _check_figures(figs)
    assert pg.no_horizontal_overflow()
    pg.shot("crossing-1366")
    # filter by train type through the form
    pg.page.locator("input[name=types][value=X2]").check()
    pg.page.locator("button", has_text="Apply").click()
    pg.page.wait_for_url("**types=X2**", wait_until="load")
    figs = pg.wait_figures()
    _check_figures(figs[:1])
    assert pg.errors == []
    pg.close()


def test_crossing_page_tablet(server, browser):
    pg = Page(browser, 768, 1024)
    pg.open(server["base"] + "/crossings/HOR-22A")
    _check_figures(pg.wait_figures())
    assert pg.no_horizontal_overflow()
    pg.shot("crossing-tablet")
    assert pg.errors == []
    pg.close()


def test_upload_through_the_page_then_passage_page(server, browser, tmp_path):
    from app.processing import synthetic as syn

    sp = syn.simulate_passage(
        "X2", 40.0, track=syn.TrackParams(pad="soft"), noise=syn.paper_noise(), seed=5
    )
    when = dt.datetime(2024, 3, 1, 12, tzinfo=dt.UTC).isoformat()
    f = tmp_path / "x2-pass.npz"
    f.write_bytes(syn.passage_file_bytes(sp, fmt="npz", metadata={"recorded_at": when}))
    pg = Page(browser)
    pg.open(server["base"] + "/upload")
    pg.page.select_option("#upload-crossing", "HOR-22A")
    # No gateway key: the signed-in engineer uploads (session cookie + X-CSRF-Token).
    pg.page.set_input_files("#upload-files", str(f))
    row = pg.page.locator("#upload-table tbody tr").first
    pg.page.wait_for_function(
        """() => { const r = document.querySelector('#upload-table tbody tr');
                   return r && ['done', 'rejected', 'failed', 'refused']
                       .includes(r.getAttribute('data-state')); }""",
        timeout=180_000,
    )
    assert row.get_attribute("data-state") == "done", row.inner_text()
    assert "analysed: max" in row.inner_text()
    pg.shot("upload-1366")
    row.locator("a").first.click()
    pg.page.wait_for_url("**/passages/*")
    figs = pg.wait_figures(120_000)
    assert len(figs) == 1 and not figs[0]["failed"]
    assert figs[0]["traces"] >= 3  # acceleration, displacement, axles (+ band)
    titles = pg.page.evaluate(
        "() => { const l = document.querySelector('[data-figure]').layout;"
        " return [l.yaxis.title.text, l.yaxis2.title.text, l.xaxis3.title.text]; }"
    )
    assert all("(" in t for t in titles), titles
    assert pg.page.locator("a", has_text="Displacement CSV").count() == 1
    pg.shot("passage-1366")
    assert pg.errors == []
    pg.close()


def test_acknowledge_alert_persists(server, browser):
    pg = Page(browser)
    pg.open(server["base"] + "/alerts")
    row = pg.page.locator("tr.alert-row.state-open").first
    alert_id = row.get_attribute("data-alert-id")
    row.locator("input[name=comment]").fill("inspection booked")
    row.locator("button", has_text="Acknowledge").click()
    pg.page.wait_for_load_state("load")
    pg.page.reload()
    again = pg.page.locator(f"tr[data-alert-id='{alert_id}']")
    assert "acknowledged" in again.get_attribute("class")
    assert f"acknowledged by {USER}" in again.inner_text()  # the signed-in user
    assert "inspection booked" in again.inner_text()
    pg.shot("alerts-1366")
    assert pg.errors == []
    pg.close()
