"""The `select` command."""

import importlib

import pytest


def test_cli_main_dispatches_and_exits_2_on_bad_input(tmp_path, capsys):
    for name in ("fsnet_jax.commands.score", "fsnet_jax.commands.convert"):
        pytest.importorskip(name)  # the lead's commands; the CLI lists them all
    cli = importlib.import_module("fsnet_jax.cli")
    assert cli.main(["select", "--pool", str(tmp_path / "x.npz"), "--method", "ransac"]) == 2
    assert "x.npz" in capsys.readouterr().err

