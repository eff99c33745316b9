"""Train type and speed identification (paper section 5, issue 4)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main
from app.processing import identification as ident
from app.processing import synthetic as syn

FS_HZ = 2000.0  # the identification works on 20 Hz content; a lower rate keeps tests fast
SOFT = syn.TrackParams(pad="soft")
STIFF = syn.TrackParams(pad="stiff")


def _passage(train: str, speed: float, seed: int, track=SOFT, **kw) -> syn.SyntheticPassage:
    return syn.simulate_passage(
        train, speed, track=track, noise=syn.NoiseParams(), fs_hz=FS_HZ, seed=seed, **kw
    )


def _labelled(p: syn.SyntheticPassage, name: str) -> ident.LabelledPassage:
    return ident.LabelledPassage(p.acc_g, p.fs_hz, p.train, p.speed_mps, source=name)


@pytest.fixture(scope="module")
def ref_passages() -> list[syn.SyntheticPassage]:
    specs = [
        ("X2", 33.0, 1),
        ("X2", 47.0, 2),
        ("X31", 36.0, 3),
        ("X31", 51.0, 4),
        ("freight", 30.0, 5),
    ]
    return [_passage(t, v, s) for t, v, s in specs]


@pytest.fixture(scope="module")
def refs(ref_passages) -> ident.ReferenceSet:
    labelled = [_labelled(p, f"ref{i}") for i, p in enumerate(ref_passages)]
    return ident.build_reference_set(labelled, cut_transients=False)


def test_reference_preparation_drops_first_and_last_bogie(ref_passages, refs):
    for p, seg in zip(ref_passages, refs.segments, strict=True):
        bogies = p.bogie_times_s
        # The kept part starts after the first bogie centre and before the second one, and
        # ends between the last two (the bogie search knows nothing of the layout).
        assert bogies[0] < seg.start_s < bogies[1]
        assert bogies[-2] < seg.end_s < bogies[-1]
        assert np.sqrt(np.mean(seg.acc**2)) == pytest.approx(1.0)
        assert 0.5 < seg.energy_fraction < 1.0


def test_own_reference_returns_its_speed_and_similarity_one(ref_passages, refs):
    p = ref_passages[1]  # X2 at 47.0 m/s, one of the references
    res = ident.identify(p.acc_g, p.fs_hz, refs)
    assert res.train_type == "X2/X31"
    assert res.best_type == "X2"
    assert res.similarity == pytest.approx(1.0, abs=0.01)
    assert abs(res.speed_mps - p.speed_mps) <= refs.params.speed_step_mps
    assert res.reference_set_version == refs.version


def test_unknown_passages_identified_with_speed(refs):
    for train, v, seed in (("X2", 41.37, 11), ("X31", 27.85, 12), ("freight", 44.2, 13)):
        p = _passage(train, v, seed, track=STIFF)
        res = ident.identify(p.acc_g, p.fs_hz, refs)
        assert res.train_type == refs.class_of(train), res
        assert abs(res.speed_mps - v) / v < 0.01, res
        assert set(res.similarities) == {"X2", "X31", "freight"}


def test_identification_is_invariant_to_amplitude_scaling(refs):
    p = _passage("X31", 43.3, 21, track=STIFF, first_bogies_missing=1)
    base = ident.identify(p.acc_g, p.fs_hz, refs)
    for k in (1e-3, 7.5):
        res = ident.identify(p.acc_g * k, p.fs_hz, refs)
        assert res.train_type == base.train_type
        assert res.speed_mps == pytest.approx(base.speed_mps, abs=1e-6)
        for t, s in base.similarities.items():
            assert res.similarities[t] == pytest.approx(s, abs=2e-4)


def test_uncut_wake_up_remains_do_not_hide_the_train(ref_passages, refs):
    # Screening may leave (part of) a wake-up burst; in the 20 Hz band it dwarfs the train.
    noise = syn.NoiseParams(wakeup=True, wakeup_duration_s=0.4, wakeup_amplitude_g=12.0)
    p = syn.simulate_passage("X31", 40.0, track=SOFT, noise=noise, fs_hz=FS_HZ, seed=2)
    guarded = ident.identify(p.acc_g, p.fs_hz, refs)
    assert guarded.train_type == "X2/X31" and guarded.best_type == "X31"
    assert abs(guarded.speed_mps - 40.0) < 0.2
    unguarded = ident.build_reference_set(
        [_labelled(q, f"ref{i}") for i, q in enumerate(ref_passages)],
        cut_transients=False,
        params=ident.IdentificationParams(onset_guard=False),
    )
    assert ident.identify(p.acc_g, p.fs_hz, unguarded).similarity < guarded.similarity - 0.1


def test_no_matching_type_returns_no_type_and_no_speed(refs):
    # A regional 2-car unit is none of the reference types: the caller must fall back.
    p = _passage("regional", 38.0, 31)
    res = ident.identify(p.acc_g, p.fs_hz, refs)
    assert res.train_type is None
    assert res.train_subtype is None
    assert res.speed_mps is None
    assert res.similarity < refs.params.type_threshold
    assert res.best_type in {"X2", "X31", "freight"}


@pytest.mark.parametrize("acc", [np.zeros(20000), np.ones(20000), np.arange(300.0)])
def test_degenerate_input_identifies_nothing_without_nans(refs, acc):
    res = ident.identify(acc, 20000.0, refs)
    assert res.train_type is None and res.speed_mps is None
    assert np.isfinite(res.similarity)
    assert all(np.isfinite(v) for v in res.similarities.values())


def test_pipeline_falls_back_to_estimated_speed_without_a_match(refs):
    pipeline = pytest.importorskip("app.processing.pipeline")
    from app.processing.passage_file import Recording

    fs = 5000.0  # the pipeline's reconstruction wants more than the identification
    p = syn.simulate_passage(
        "regional", 38.0, track=SOFT, noise=syn.NoiseParams(), seed=31, fs_hz=fs
    )
    rec = Recording(acc_g=p.acc_g, fs_hz=p.fs_hz, format="npy")
    result = pipeline.analyse_passage(rec, references=refs)
    assert result.status == "ok", result.reject_reason
    assert result.train_type is None
    assert result.speed_source == "estimated"
    assert result.speed_mps is not None and result.speed_mps > 0
    assert result.reference_set_version == refs.version
    # ... and a matching passage takes the identified speed.
    q = syn.simulate_passage("X2", 38.0, track=SOFT, noise=syn.NoiseParams(), seed=32, fs_hz=fs)
    matched = pipeline.analyse_passage(
        Recording(acc_g=q.acc_g, fs_hz=q.fs_hz, format="npy"), references=refs
    )
    assert matched.speed_source == "identified"
    assert matched.train_type == "X2/X31"
    assert abs(matched.speed_mps - 38.0) / 38.0 < 0.01


def test_a_short_reference_does_not_match_part_of_a_long_train(ref_passages):
    # Coverage floor: a 2-car regional unit fits one car junction of an X2 almost perfectly,
    # but leaves most of the X2's energy unexplained.
    regional = _passage("regional", 40.0, 41)
    refs = ident.build_reference_set([_labelled(regional, "r")], cut_transients=False)
    x2 = ref_passages[0]
    res = ident.identify(x2.acc_g, x2.fs_hz, refs)
    assert res.train_type is None
    loose = ident.build_reference_set(
        [_labelled(regional, "r")],
        cut_transients=False,
        params=ident.IdentificationParams(coverage_tolerance=0.0),
    )
    assert ident.identify(x2.acc_g, x2.fs_hz, loose).similarity > res.similarity + 0.2


def test_subtypes_separate_only_where_allowed(ref_passages, refs):
    p = _passage("X31", 44.4, 51)
    auto = ident.identify(p.acc_g, p.fs_hz, refs)
    assert auto.train_type == "X2/X31"
    labelled = [_labelled(q, f"ref{i}") for i, q in enumerate(ref_passages)]
    # Two references per subtype are few: a lower subtype threshold keeps the test about the
    # rule (one member above it -> subtype; separation off -> none), not about its level.
    params = ident.IdentificationParams(subtype_threshold=0.90)
    forced = ident.build_reference_set(
        labelled, cut_transients=False, separate_subtypes=True, params=params
    )
    never = ident.build_reference_set(
        labelled, cut_transients=False, separate_subtypes=False, params=params
    )
    res = ident.identify(p.acc_g, p.fs_hz, forced)
    assert res.similarities["X31"] >= 0.90 > res.similarities["X2"]
    assert res.train_subtype == "X31"
    assert ident.identify(p.acc_g, p.fs_hz, never).train_subtype is None
    assert never.version != forced.version
    if refs.separable["X2/X31"]:
        assert auto.train_subtype == "X31"


def test_subtype_from_the_wheelbase_check(ref_passages):
    labelled = [_labelled(q, f"ref{i}") for i, q in enumerate(ref_passages)]
    refs = ident.build_reference_set(
        labelled,
        cut_transients=False,
        separate_subtypes=False,
        params=ident.IdentificationParams(subtype_rule="wheelbase"),
    )
    for train, v, seed in (("X2", 29.0, 101), ("X31", 52.5, 102)):
        p = _passage(train, v, seed)
        res = ident.identify(p.acc_g, p.fs_hz, refs)
        assert res.train_type == "X2/X31"
        assert res.train_subtype == train, res
        other = "X31" if train == "X2" else "X2"
        assert abs(res.wheelbase_mismatch[train]) <= 0.05 < abs(res.wheelbase_mismatch[other])


def test_batched_correlation_matches_the_plain_loop(ref_passages):
    # A coarser grid keeps the plain loop (one correlation per speed) fast enough for the suite.
    params = ident.IdentificationParams(speed_step_mps=0.4)
    refs = ident.build_reference_set(
        [_labelled(q, f"ref{i}") for i, q in enumerate(ref_passages[1:3])],
        cut_transients=False,
        params=params,
    )
    p = _passage("X2", 38.8, 61, track=STIFF)
    fast = ident.identify(p.acc_g, p.fs_hz, refs)
    slow = ident.identify_loop(p.acc_g, p.fs_hz, refs)
    assert fast.train_type == slow.train_type == "X2/X31"
    for t in refs.train_types:
        assert fast.similarities[t] == pytest.approx(slow.similarities[t], abs=0.01), t
        assert abs(fast.candidate_speeds_mps[t] - slow.candidate_speeds_mps[t]) <= 0.4, t


def test_reference_set_version_and_serialisation(ref_passages, refs):
    labelled = [_labelled(p, f"ref{i}") for i, p in enumerate(ref_passages)]
    again = ident.build_reference_set(labelled, cut_transients=False)
    assert again.version == refs.version and len(refs.version) == 64
    fewer = ident.build_reference_set(labelled[:-1], cut_transients=False)
    assert fewer.version != refs.version
    data = refs.to_bytes()
    back = ident.ReferenceSet.from_bytes(data)
    assert back.version == refs.version
    p = ref_passages[2]
    assert ident.identify(p.acc_g, p.fs_hz, back) == ident.identify(p.acc_g, p.fs_hz, refs)
    with pytest.raises(ValueError, match="version"):
        ident.ReferenceSet(
            segments=refs.segments[:-1],
            classes=refs.classes,
            separable=refs.separable,
            params=refs.params,
            version=refs.version,
        )


def test_reference_with_too_few_bogies_is_skipped_or_refused():
    p = _passage("X2", 40.0, 71)
    one_bogie = p.acc_g[: int((p.bogie_times_s[1] - 0.02) * p.fs_hz)]
    bad = ident.LabelledPassage(one_bogie, p.fs_hz, "X2", 40.0, source="short")
    good = _labelled(p, "good")
    refs = ident.build_reference_set([bad, good], cut_transients=False)
    assert [s.source for s in refs.segments] == ["good"]
    assert refs.skipped and refs.skipped[0][0] == "short"
    with pytest.raises(ident.ReferenceError, match="short"):
        ident.build_reference_set([bad, good], cut_transients=False, strict=True)


def _write_refs(tmp_path, passages):
    d = tmp_path / "refs"
    d.mkdir()
    for i, p in enumerate(passages):
        (d / f"ref{i}.csv").write_bytes(
            syn.passage_file_bytes(p, "csv", metadata=syn.labelled_metadata(p))
        )
    # An unlabelled file in the directory is not a reference.
    (d / "unlabelled.csv").write_bytes(syn.passage_file_bytes(passages[0], "csv"))
    return d


def test_load_reference_dir(tmp_path, ref_passages, refs):
    d = _write_refs(tmp_path, ref_passages)
    loaded = ident.load_reference_dir(d, cut_transients=False)
    assert loaded.train_types == ["X2", "X31", "freight"]
    assert [n for n, _ in loaded.skipped] == ["unlabelled.csv"]
    # CSV keeps 9 significant digits: same references up to rounding, not the same bytes.
    assert len(loaded.segments) == len(refs.segments)
    with pytest.raises(ident.ReferenceError):
        ident.load_reference_dir(tmp_path / "nothing-here")


def test_cli_identify_json(tmp_path, capsys, ref_passages):
    d = _write_refs(tmp_path, ref_passages)
    x31 = _passage("X31", 39.9, 81)
    other = _passage("regional", 33.0, 82)
    f1, f2 = tmp_path / "x31.csv", tmp_path / "other.npz"
    f1.write_bytes(syn.passage_file_bytes(x31, "csv"))
    f2.write_bytes(syn.passage_file_bytes(other, "npz"))
    rc = main(["identify", str(f1), str(f2), "--references", str(d), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["reference_set"]["version"] == out["passages"][0]["reference_set_version"]
    first, second = out["passages"]
    assert first["file"] == str(f1)
    assert first["train_type"] == "X2/X31"
    assert abs(first["speed_mps"] - 39.9) / 39.9 < 0.01
    assert set(first["similarities"]) == {"X2", "X31", "freight"}
    assert second["train_type"] is None and second["speed_mps"] is None


def test_cli_identify_reports_bad_reference_dir(tmp_path, capsys):
    f = tmp_path / "p.csv"
    f.write_bytes(syn.passage_file_bytes(_passage("X2", 40.0, 91), "csv"))
    assert main(["identify", str(f), "--references", str(tmp_path / "none")]) == 2
    assert "references" in capsys.readouterr().err
