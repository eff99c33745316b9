"""``crossmon analyze --beta-prior MEAN,STD``: reaches the result, bad values are refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.cli import main


@pytest.fixture(scope="module")
def passage_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from app.processing.synthetic import NoiseParams, passage_file_bytes, simulate_passage

    path = tmp_path_factory.mktemp("beta") / "p.npz"
    passage = simulate_passage("regional", 35.0, noise=NoiseParams(), cars=1, seed=7)
    path.write_bytes(passage_file_bytes(passage, "npz"))
    return path


def _params(capsys, *argv: str) -> dict:
    assert main(["analyze", *argv, "--json"]) == 0
    (line,) = capsys.readouterr().out.splitlines()
    row = json.loads(line)
    assert row["status"] == "ok"
    return row["params"]


def test_beta_prior_reaches_the_result(capsys, passage_file) -> None:
    alone = _params(capsys, str(passage_file))
    assert "basin_beta_prior" not in alone
    assert alone["basin_beta_own_per_m"] == alone["basin_beta_per_m"]
    # A confident prior away from the passage's own beta pulls the combined beta toward it.
    target = alone["basin_beta_own_per_m"] + 0.2
    p = _params(capsys, str(passage_file), "--beta-prior", f"{target},0.001")
    assert p["basin_beta_prior"] == [target, 0.001]
    assert p["basin_beta_own_per_m"] == alone["basin_beta_own_per_m"]
    assert abs(p["basin_beta_per_m"] - target) < 0.01


@pytest.mark.parametrize("value", ["abc", "0.9", "0.9,0.05,1", "0.9,-0.05", "0,0.05", "nan,0.1"])
def test_bad_beta_prior_is_a_clear_error(capsys, passage_file, value) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(passage_file), f"--beta-prior={value}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--beta-prior" in err and ("MEAN,STD" in err or "positive" in err)
