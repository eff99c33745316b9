"""Acceptance 8: every bad-input class gets the right 4xx with a clear problem-details body,
and leaves no passage row, job row, stored file or temp file behind."""

from __future__ import annotations

import asyncio
import gzip
import io
import tarfile
import zipfile

import pytest

from app.api.ingestion import read_limited
from app.api.problems import ProblemError
from tests.api.helpers import ADMIN, CODE, gz, passage_csv

GOOD = passage_csv(seed=7)

# name -> (body, content type, status, problem code, a word the message must contain)
FILE_CASES = {
    "malformed": (GOOD.replace(b"\n0.", b"\nabc0.", 1), "text/csv", 422, "non_numeric", "number"),
    "binary garbage": (
        bytes(range(256)) * 40,
        "application/octet-stream",
        422,
        "unknown_format",
        "format",
    ),
    "truncated gzip": (gz(GOOD)[:2000], "application/gzip", 422, "truncated_gzip", "truncated"),
    "NaN": (GOOD.replace(b"\n0.", b"\nnan\n0.", 1), "text/csv", 422, "non_finite", "NaN"),
    "wrong unit": (GOOD.replace(b"acc_g", b"acc_furlong"), "text/csv", 422, "unknown_unit", "unit"),
    "missing sample rate": (
        GOOD.replace(b"# fs_hz: 2000\n", b""),
        "text/csv",
        422,
        "missing_fs",
        "sample rate",
    ),
    "too short": (passage_csv(seconds=0.5), "text/csv", 422, "too_short", "1 s"),
    "too long": (passage_csv(seconds=130, fs_hz=100), "text/csv", 422, "too_long", "120 s"),
    "empty": (b"", "text/csv", 422, "empty", "empty"),
    "wrong crossing in metadata": (
        passage_csv(crossing="OTHER-1"),
        "text/csv",
        422,
        "crossing_mismatch",
        "OTHER-1",
    ),
    "bad recorded_at metadata": (
        passage_csv(recorded_at="yesterday"),
        "text/csv",
        422,
        "bad_metadata",
        "ISO 8601",
    ),
    "json content type": (GOOD, "application/json", 415, "unsupported_media_type", "text/csv"),
    "form-urlencoded (curl default)": (
        GOOD,
        "application/x-www-form-urlencoded",
        415,
        "unsupported_media_type",
        "Content-Type",
    ),
}


def assert_problem(r, status: int, code: str, word: str) -> None:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert body["status"] == status and body["code"] == code, body
    assert body["type"] == f"/problems/{code}"
    assert word.lower() in body["detail"].lower(), body["detail"]


def test_every_bad_file_class_is_refused_and_nothing_is_stored(api):
    for name, (body, ctype, status, code, word) in FILE_CASES.items():
        r = api.upload(body, content_type=ctype)
        try:
            assert_problem(r, status, code, word)
            api.assert_nothing_stored()
        except AssertionError as exc:
            raise AssertionError(f"case {name!r}: {exc}") from exc
    # Multipart without the 'file' field, and with a bad file in it.
    r = api.client.post(
        f"/api/v1/crossings/{CODE}/passages",
        headers=api.auth,
        files={"other": ("x.csv", GOOD, "text/csv")},
    )
    assert_problem(r, 422, "missing_file", "file")
    r = api.client.post(
        f"/api/v1/crossings/{CODE}/passages",
        headers=api.auth,
        files={"file": ("x.csv", FILE_CASES["NaN"][0], "text/csv")},
    )
    assert_problem(r, 422, "non_finite", "NaN")
    api.assert_nothing_stored()
    # The same good file is then accepted: the refusals did not poison anything.
    assert api.upload(GOOD).status_code == 202


def test_missing_content_type_and_bad_query(api):
    r = api.client.post(f"/api/v1/crossings/{CODE}/passages", content=GOOD, headers=api.auth)
    assert_problem(r, 415, "unsupported_media_type", "accepted")
    r = api.upload(GOOD, params={"fs_hz": "-5"})
    assert_problem(r, 422, "validation_error", "fs_hz")
    r = api.upload(GOOD, params={"recorded_at": "not a time"})
    assert_problem(r, 422, "validation_error", "recorded_at")
    api.assert_nothing_stored()


def test_oversized_body_is_refused_by_content_length_and_by_count(api):
    limit = api.settings.max_upload_bytes
    big = b"0.1\n" * (limit // 4 + 10)
    r = api.upload(big)
    assert_problem(r, 413, "payload_too_large", str(limit))
    assert r.json()["limit_bytes"] == limit

    def chunks():  # no Content-Length: the server must count while streaming
        for _ in range(limit // 65536 + 4):
            yield b"0" * 65536

    r = api.upload(chunks())
    assert_problem(r, 413, "payload_too_large", "limit")
    api.assert_nothing_stored()


def test_read_limited_stops_reading_at_the_limit():
    consumed = []

    async def stream():
        for i in range(1000):
            consumed.append(i)
            yield b"x" * 1000

    with pytest.raises(ProblemError) as exc:
        asyncio.run(read_limited(stream(), None, 10_000))
    assert exc.value.status == 413
    assert len(consumed) == 11  # one chunk past the limit, never the rest of the body
    consumed.clear()
    with pytest.raises(ProblemError):
        asyncio.run(read_limited(stream(), str(50_000_000), 10_000))
    assert consumed == []  # refused on the declared length alone


def test_auth_failures(api):
    c = api.client
    url = f"/api/v1/crossings/{CODE}/passages"
    h = {"Content-Type": "text/csv"}
    assert_problem(c.post(url, content=GOOD, headers=h), 401, "missing_credentials", "Bearer")
    r = c.post(url, content=GOOD, headers={**h, "Authorization": "Bearer cmk_nope_nope"})
    assert_problem(r, 401, "invalid_credentials", "key")
    assert r.headers["www-authenticate"] == "Bearer"
    # Not a gateway key and not a user token (the admin token, an admin, may upload).
    r = c.post(url, content=GOOD, headers={**h, "Authorization": "Bearer not-a-token"})
    assert_problem(r, 401, "invalid_credentials", "token")
    r = api.upload(GOOD, code="NOPE-1")
    assert_problem(r, 404, "unknown_crossing", "NOPE-1")
    assert c.post("/api/v1/crossings", json={"code": "HOR-9"}, headers=ADMIN).status_code == 201
    assert_problem(api.upload(GOOD, code="HOR-9"), 403, "key_not_scoped", "HOR-9")
    # A revoked key stops working at once.
    keys = c.get("/api/v1/keys", headers=ADMIN).json()
    assert c.post(f"/api/v1/keys/{keys[0]['id']}:revoke", headers=ADMIN).status_code == 200
    assert_problem(api.upload(GOOD), 401, "invalid_credentials", "revoked")
    api.assert_nothing_stored()


# --- archives --------------------------------------------------------------------------------


def make_zip(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def make_tar(members: dict[str, bytes], symlink: str | None = None, mode: str = "w:gz") -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode=mode) as tf:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            info.mtime = 1_500_000_000
            tf.addfile(info, io.BytesIO(data))
        if symlink:
            info = tarfile.TarInfo(symlink)
            info.type = tarfile.SYMTYPE
            info.linkname = "/etc/passwd"
            tf.addfile(info)
    return buf.getvalue()


def batch(api, body: bytes, ctype: str = "application/zip"):
    return api.client.post(
        f"/api/v1/crossings/{CODE}/passages:batch",
        content=body,
        headers={**api.auth, "Content-Type": ctype},
    )


def test_zip_with_a_bad_member_keeps_the_good_ones(api):
    good2 = passage_csv(seed=8)
    body = make_zip(
        {
            "a.csv": GOOD,
            "bad.csv": FILE_CASES["NaN"][0],
            "dir/b.csv.gz": gz(good2),
            "__MACOSX/._a.csv": b"\x00junk",
        }
    )
    r = batch(api, body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert (out["accepted"], out["duplicates"], out["rejected"]) == (2, 0, 1)
    by_name = {m["name"]: m for m in out["results"]}
    assert set(by_name) == {"a.csv", "bad.csv", "dir/b.csv.gz"}
    assert by_name["bad.csv"]["status_code"] == 422
    assert by_name["bad.csv"]["problem"]["code"] == "non_finite"
    assert by_name["a.csv"]["status_code"] == 202 and by_name["a.csv"]["passage_id"]
    assert api.counts() == (2, 2)
    assert len(api.store.keys()) == 2 and api.store.tmp_files() == []
    # The same archive again: all duplicates, nothing new.
    again = batch(api, body).json()
    assert (again["accepted"], again["duplicates"], again["rejected"]) == (0, 2, 1)
    assert api.counts() == (2, 2)


def test_archive_with_only_bad_members_is_422_and_stores_nothing(api):
    r = batch(api, make_zip({"bad.csv": FILE_CASES["NaN"][0], "short.csv": passage_csv(0.5)}))
    assert_problem(r, 422, "no_valid_members", "none")
    codes = sorted(m["problem"]["code"] for m in r.json()["results"])
    assert codes == ["non_finite", "too_short"]
    api.assert_nothing_stored()


@pytest.mark.parametrize(
    "name", ["../evil.csv", "/etc/cron.d/x.csv", "a/../../b.csv", "C:/x.csv", "..\\win.csv"]
)
def test_path_traversal_names_refuse_the_whole_archive(api, name):
    members = {"ok.csv": GOOD, name: passage_csv(seed=9)}
    for body, ctype in (
        (make_zip(members), "application/zip"),
        (make_tar(members), "application/gzip"),
    ):
        r = batch(api, body, ctype)
        assert_problem(r, 422, "unsafe_member_name", "traversal")
        api.assert_nothing_stored()


def test_hostile_archives(api):
    # A symlink member.
    r = batch(api, make_tar({"ok.csv": GOOD}, symlink="link.csv"), "application/x-tar")
    assert_problem(r, 422, "unsafe_member_type", "link")
    # Too many members.
    api.settings.max_batch_members = 3
    r = batch(api, make_zip({f"p{i}.csv": passage_csv(seed=i) for i in range(4)}))
    assert_problem(r, 413, "too_many_members", "3")
    api.settings.max_batch_members = 1000
    # Zip bomb: 40 MB of zeros in ~40 KB, next to a good file.
    bomb = make_zip({"ok.csv": GOOD, "zeros.csv": b"0" * 40_000_000})
    assert len(bomb) < 200_000
    assert_problem(batch(api, bomb), 413, "archive_bomb", "expands")
    tar_bomb = make_tar({"ok.csv": GOOD, "zeros.csv": b"0" * 40_000_000})
    assert_problem(batch(api, tar_bomb, "application/gzip"), 413, "archive_bomb", "expands")
    # Total expanded size above the configured limit, at a plausible ratio.
    api.settings.max_batch_expanded_bytes = 50_000
    r = batch(api, make_zip({"a.csv": GOOD, "b.csv": passage_csv(seed=10)}))
    assert_problem(r, 413, "archive_bomb", "50000")
    api.settings.max_batch_expanded_bytes = 1 << 30
    # Not an archive, a broken one, a wrong content type.
    assert_problem(batch(api, GOOD, "application/octet-stream"), 415, "unsupported_archive", "zip")
    assert_problem(batch(api, make_zip({"a.csv": GOOD})[:-30]), 422, "bad_archive", "zip")
    assert_problem(batch(api, GOOD, "text/csv"), 415, "unsupported_media_type", "zip")
    api.assert_nothing_stored()


def test_tar_gz_batch_and_member_mtime(api):
    r = batch(api, make_tar({"x/1.csv": GOOD, "x/2.tsv": passage_csv(seed=11)}), "application/gzip")
    assert r.status_code == 200, r.text
    assert r.json()["accepted"] == 2
    pid = r.json()["results"][0]["passage_id"]
    # No recorded_at in the files: the member's mtime (UTC epoch) stands in.
    assert api.client.get(f"/api/v1/passages/{pid}").json()["recorded_at"].startswith("2017-07-14")


def test_gzip_single_upload_keeps_compressed_bytes(api):
    data = gz(passage_csv(seed=12))
    r = api.upload(data, content_type="application/gzip")
    assert r.status_code == 202, r.text
    assert api.store.get(r.json()["sha256"]) == data
    assert api.client.get(r.json()["status_url"]).json()["format"] == "csv.gz"
    assert gzip.decompress(api.client.get(r.json()["status_url"] + "/raw").content)
