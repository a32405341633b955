"""The `fsnet-jax` parser: every command of `cli.COMMANDS` is registered from its module."""

from __future__ import annotations

import importlib

import pytest

from fsnet_jax.cli import COMMANDS, FORWARDED_COMMANDS, build_parser, main


def _words(text: str) -> str:
    return " ".join(text.split())


def test_top_level_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = _words(capsys.readouterr().out)
    for name, (_, help_text) in {**COMMANDS, **FORWARDED_COMMANDS}.items():
        assert f"{name} {help_text}" in out


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_command_help_is_its_docstring_and_runs_its_module(name, capsys):
    module = importlib.import_module(COMMANDS[name][0])
    with pytest.raises(SystemExit) as exit_info:
        main([name, "--help"])
    assert exit_info.value.code == 0
    # The description is the docstring's second paragraph, rewrapped by argparse.
    description = module.__doc__.split("\n\n")[1]
    assert _words(description) in _words(capsys.readouterr().out)
    parser = build_parser()
    assert parser._subparsers._group_actions[0].choices[name].get_default("func") is module.run
