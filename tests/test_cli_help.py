"""The ``ssmm`` command as a user meets it: every subcommand's ``--help`` names the subcommand,
and an unknown name (a typo'd scenario or regression reference) exits 2 with a "did you mean"
and the list of known names, before anything is built or run. Behavioural checks of the CLI
through its entry point (``harness.cli.main``), not of physics."""
import argparse

import pytest

from harness import cli


def _subcommands():
    actions = [a for a in cli.parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return sorted(actions[0].choices)


@pytest.mark.parametrize("name", _subcommands())
def test_every_subcommand_help_names_it(name, capsys):
    assert cli.main([name, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: ssmm {name}"), out[:200]
    assert "``" not in out  # no reStructuredText markup in what the terminal shows


@pytest.mark.parametrize("argv, typo, meant", [
    (["run", "stright"], "stright", "straight"),
    (["regress", "straigt"], "straigt", "straight"),
    (["export-ssp", "trun", "--out", "x.ssp"], "trun", "turn"),
])
def test_unknown_name_exits_2_with_did_you_mean(argv, typo, meant, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"{typo!r}" in err and f"did you mean {meant!r}?" in err and "one of" in err, err
    assert not list(tmp_path.iterdir())  # refused before anything ran or was written
