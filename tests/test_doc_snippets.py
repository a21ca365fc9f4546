"""The snippets of README.md and docs/*.md run as written.

A fenced ``bash`` / ``sh`` / ``python`` block preceded by the line ``<!-- runnable -->`` is run, the
blocks of one page in order in one temporary folder (a later block may use what an earlier one
wrote, e.g. ``straight.ssp``), each of them expected to exit 0. The folder holds ``examples/``
(the repository's) and ``build/`` (the session's freshly built FMUs) as a checkout does after
``ssmm build``. Two things are changed for the test, both listed here: the stop times are shortened
(``SHORTER``), and ``ssmm`` commands that use FMUs get ``--fmus`` with the session's FMUs.
"""
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fmu_helpers import ecos, fmu_dir, fmus, fmusim  # noqa: F401 - session fixtures

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
MARK = "<!-- runnable -->"
FENCE = re.compile(r"^<!-- runnable -->[ \t]*\n```(\w+)[^\n]*\n(.*?)^```[ \t]*$", re.M | re.S)
LANGUAGES = {"bash": "bash", "sh": "bash", "shell": "bash", "console": "bash", "python": "python"}

#: (pattern, replacement): the stop times of the snippets, shortened for the test
SHORTER = [(r"--stop-time \d+(\.\d+)?", "--stop-time 0.05"),
           (r"--stopTime \d+(\.\d+)?", "--stopTime 0.05"),
           (r"simulate_until\(\d+ \* 10\*\*9\)", "simulate_until(5 * 10**7)"),
           (r"step_until\(\d+(\.\d+)?\)", "step_until(0.05)")]
#: ssmm subcommands that take --fmus: given the session's FMUs
FMU_COMMANDS = re.compile(r"\bssmm (run|rerun|export-ssp|validate|regress|sweep)\b")
#: what makes a snippet need the FMUs (then its page's test is slow)
NEEDS_FMUS = re.compile(r"\bbuild/\S*\.fmu|\.ssp\b|" + FMU_COMMANDS.pattern)


def snippets(path):
    """The runnable snippets of a page: (line, language, code), in the page's order."""
    text = path.read_text(encoding="utf-8")
    found = []
    for m in FENCE.finditer(text):
        language = m.group(1).lower()
        assert language in LANGUAGES, f"{path.name}:{text[:m.start()].count(chr(10)) + 1}: " \
            f"a runnable block must be one of {sorted(LANGUAGES)}, not {language!r}"
        found.append((text[:m.start()].count("\n") + 1, LANGUAGES[language], m.group(2)))
    assert len(found) == text.count(MARK), f"{path.name}: a {MARK} mark is not right before a fenced block"
    return found


def _pages():
    for page in PAGES:
        found = snippets(page)
        if found:
            slow = any(NEEDS_FMUS.search(code) for _, _, code in found) or any(
                language == "python" for _, language, _ in found)  # numba compiles: seconds at least
            yield pytest.param(page, marks=[pytest.mark.slow] if slow else [], id=str(page.relative_to(REPO)))


def shortened(code, fmu_dir):
    for pattern, replacement in SHORTER:
        code = re.sub(pattern, replacement, code)
    return FMU_COMMANDS.sub(lambda m: f"{m.group(0)} --fmus {fmu_dir}", code)


def test_the_pages_have_runnable_snippets():
    """The snippets item 7 of issue 27 names are marked runnable (and so run below)."""
    guide = "\n".join(code for _, _, code in snippets(REPO / "docs" / "fmu-guide.md"))
    for what in ("fmusim ", "examples/torques.csv", "log_output_level", "EcosSimulation", "ssmm ecos-path",
                 "ssmm export-ssp"):
        assert what in guide, what
    assert any("aba(model, data" in code for _, _, code in snippets(REPO / "docs" / "python.md"))


def test_every_shortening_applies():
    """Each SHORTER pattern still matches some snippet: a reworded snippet is not run at full length."""
    codes = "\n".join(code for page in PAGES for _, _, code in snippets(page))
    for pattern, _ in SHORTER:
        assert re.search(pattern, codes), f"no runnable snippet matches {pattern!r} any more"


def test_torques_csv_holds_plant_inputs():
    """examples/torques.csv: "time" first, then inputs of the plant FMU, times increasing."""
    import csv

    from ssmm_core.parsers import machine

    _TORQUES = machine.load(None).plant_torque_inputs()  # the default machine's plant FMU's
    with open(REPO / "examples" / "torques.csv", encoding="utf-8", newline="") as fh:
        header, *rows = list(csv.reader(fh))
    assert header[0] == "time" and header[1:] and set(header[1:]) <= set(_TORQUES), header
    times = [float(r[0]) for r in rows]
    assert times == sorted(times) and all(len(r) == len(header) for r in rows)


def test_ecos_path_prints_a_runnable_copy(capsys):
    pytest.importorskip("ecospy")
    from harness import cli

    assert cli.main(["ecos-path"]) == 0
    exe = Path(capsys.readouterr().out.strip())
    assert exe.is_file() and os.access(exe, os.X_OK), exe
    assert cli.main(["ecos-path"]) == 0 and Path(capsys.readouterr().out.strip()) == exe  # reused


@pytest.mark.parametrize("page", list(_pages()))
def test_snippets_run(page, request, tmp_path):
    found = snippets(page)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    path = [str(Path(sys.executable).parent)]  # python, ssmm: those of this environment
    codes = "\n".join(code for _, _, code in found)
    fmu_dir = None
    if NEEDS_FMUS.search(codes):
        fmu_dir = request.getfixturevalue("fmu_dir")
        (tmp_path / "build").symlink_to(fmu_dir, target_is_directory=True)
    if re.search(r"^\s*fmusim\b", codes, re.M):
        path.append(str(Path(request.getfixturevalue("fmusim")).parent))
    if "ecos" in codes:
        request.getfixturevalue("ecos")  # skips (fails on CI) where the ecos host cannot run
    if "libcosimpy" in codes:
        pytest.importorskip("libcosimpy")
    env["PATH"] = os.pathsep.join([*path, env.get("PATH", "")])
    (tmp_path / "examples").symlink_to(REPO / "examples", target_is_directory=True)
    for line, language, code in found:
        code = shortened(code, fmu_dir)
        script = tmp_path / f"snippet_{line}.{'py' if language == 'python' else 'sh'}"
        script.write_text(code, encoding="utf-8")
        command = [sys.executable, script.name] if language == "python" else \
            [shutil.which("bash") or "bash", "-euo", "pipefail", script.name]
        run = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
        assert run.returncode == 0, (f"{page.name}:{line} ({language}) exited {run.returncode}:\n{code}\n"
                                     f"--- stdout\n{run.stdout[-3000:]}\n--- stderr\n{run.stderr[-3000:]}")
        if "log_output_level" in code:  # libcosim's log level set: no flood of set-up messages
            assert len((run.stdout + run.stderr).splitlines()) < 20, run.stdout + run.stderr
