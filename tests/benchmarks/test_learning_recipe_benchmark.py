"""benchmarks/learning_recipe.py: arguments it cannot use are refused before any run starts."""

from __future__ import annotations

import types

import pytest
from fsnet_testing import load_benchmark


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("learning_recipe")


@pytest.mark.parametrize("override", ["--config.seed=3", "--config.data.seed=3"])
def test_refuses_a_seed_override(bench, override, tmp_path, capsys, monkeypatch):
    # It used to override every seed folder's seed: both seeds trained the same run.
    launched = []
    monkeypatch.setattr(bench, "run_command", lambda cmd, **kwargs: (
        launched.append(cmd), types.SimpleNamespace(returncode=1))[1])
    with pytest.raises(SystemExit) as stop:
        bench.main(["--workdir", str(tmp_path / "w"), "--out", str(tmp_path / "r.json"),
                    override])
    assert stop.value.code == 2
    assert f"{override.partition('=')[0]}: set per run by --seeds" in capsys.readouterr().err
    assert not launched and not (tmp_path / "w").exists()
