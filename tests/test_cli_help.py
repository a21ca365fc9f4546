"""The ``ssmm`` command as a user meets it: every subcommand's ``--help`` names the subcommand,
and an unknown name (a typo'd scenario or regression reference) exits 2 with a "did you mean"
and the list of known names, before anything is built or run. Behavioural checks of the CLI
through its entry point (``harness.cli.main``), not of physics. Help needs no extra: every
``--help`` works with the optional dependencies (pyproject.toml's extras) unimportable."""
import argparse
import json
import subprocess
import sys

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


#: the modules of pyproject.toml's extras (harness, symbolic, bench, urdf): none is needed for help
EXTRA_MODULES = ("pythonfmu", "fmpy", "lxml", "matplotlib", "dask", "distributed", "fsspec", "sympy",
                 "mujoco", "pinocchio", "xacrodoc", "yourdfpy")

_HELP_WITHOUT_EXTRAS = """
import contextlib, io, json, sys
for name in sys.argv[2:]:
    sys.modules[name] = None  # import raises ImportError, as when the package is not installed
from harness import cli
failed = {}
for name in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main([name, "--help"])
    if code != 0 or not out.getvalue().startswith(f"usage: ssmm {name}"):
        failed[name] = (code, err.getvalue().strip()[-300:])
print(json.dumps(failed))
"""


def test_every_subcommand_help_works_without_the_extras():
    """Behaviour: ``ssmm NAME --help`` prints NAME's usage for every subcommand in a process in
    which no module of an extra can be imported (e.g. bench-symbolic without SymPy)."""
    run = subprocess.run([sys.executable, "-c", _HELP_WITHOUT_EXTRAS, json.dumps(_subcommands()), *EXTRA_MODULES],
                         capture_output=True, text=True, encoding="utf-8", timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert json.loads(run.stdout.strip().splitlines()[-1]) == {}
