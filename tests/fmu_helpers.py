"""Shared FMU test fixtures: the FMUs built fresh once per session, the independent FMI hosts
(fmusim, the ecos CLI), and an instance wrapper around fmpy's FMU2Slave that captures the FMU's
log messages."""
import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from harness.fmu import build
from harness.cosim.master import capturing_callbacks

SCRIPTS = {"drivetrain": "ssmm_drivetrain.py", "pid": "ssmm_arm_pid.py", "dynamics": "ssmm_dynamics.py",
           "signals": "ssmm_signals.py"}
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    info = {}
    for key, script in SCRIPTS.items():
        path = build.build_fmu(build.FMU_SRC / script, out)
        md = read_model_description(str(path))
        unzip = extract(str(path), unzipdir=str(out / f"{key}_x"))
        info[key] = {"path": path, "md": md, "dir": unzip,
                     "vr": {v.name: v.valueReference for v in md.modelVariables}}
    return info


@pytest.fixture(scope="session")
def fmus3(fmu_dir):
    """The FMI 3.0 FMUs of every fmu_src/ssmm_*.py, built fresh once per session into the fmi3/
    subfolder of the session's FMI 2.0 FMUs (``ssmm build --fmi 3``): key -> path, md, dir, vr."""
    out = build.fmi_dir(fmu_dir, 3)
    info = {}
    for key, script in SCRIPTS.items():
        path = build.build_fmu(build.FMU_SRC / script, out, fmi=3)
        md = read_model_description(str(path))
        info[key] = {"path": path, "md": md, "dir": extract(str(path), unzipdir=str(out / f"{key}_x")),
                     "vr": {v.name: v.valueReference for v in md.modelVariables}}
    return info


@pytest.fixture(scope="session")
def fmu_dir(fmus):
    """The folder of the session's freshly built FMUs (every fmu_src/ssmm_*.py)."""
    return fmus["dynamics"]["path"].parent


def _tool(path_or_none, what):
    """The tool's path, else a skip saying what is missing (a failure under CI, which has it)."""
    if path_or_none:
        return path_or_none
    if os.environ.get("CI"):
        pytest.fail(f"{what} is missing on CI")
    pytest.skip(f"{what} is not installed here")


@pytest.fixture(scope="session")
def fmusim():
    path = Path(os.environ.get("SSMM_FMUSIM", REPO.parent / "shared" / "tools" / "fmusim" / "fmusim"))
    return _tool(str(path) if path.is_file() else shutil.which("fmusim"),
                 "fmusim (the reference FMI importer: on PATH, at ../shared/tools/fmusim/fmusim beside "
                 "the repository, or at $SSMM_FMUSIM)")


@pytest.fixture(scope="session")
def ecos(tmp_path_factory):
    """The ecos CLI of the ecospy wheel (shipped without the executable bit: copied, chmod'ed)."""
    try:
        import ecospy
    except ImportError:
        return _tool(None, "ecospy (pip install ecospy; .ci/run installs it)")
    binary = Path(ecospy.__file__).parent / "binaries" / "ecos"
    exe = tmp_path_factory.mktemp("ecos") / "ecos"
    shutil.copy(binary, exe)
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    probe = subprocess.run([str(exe), "--version"], capture_output=True, text=True)
    return _tool(str(exe) if probe.returncode == 0 else None,
                 f"a runnable ecos CLI (needs Debian libtbb12, which .ci/run installs): "
                 f"{probe.stderr.strip()[:200]}")


class Instance:
    """An FMU2Slave with a capturing logger."""

    def __init__(self, fmu, name, params=None, booleans=None, integers=None, strings=None):
        self.md, self.vr = fmu["md"], fmu["vr"]
        self.messages = []
        cb = self._cb = capturing_callbacks(self.messages)  # kept alive as long as the FMU
        self.f = FMU2Slave(guid=self.md.guid, unzipDirectory=fmu["dir"],
                           modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.f.instantiate(callbacks=cb, loggingOn=True)
        self.f.setupExperiment(startTime=0.0)
        self.f.enterInitializationMode()
        for k, v in (params or {}).items():
            self.set(k, v)
        for k, v in (booleans or {}).items():
            self.f.setBoolean([self.vr[k]], [v])
        for k, v in (integers or {}).items():
            self.f.setInteger([self.vr[k]], [v])
        for k, v in (strings or {}).items():
            self.f.setString([self.vr[k]], [v])
        self.f.exitInitializationMode()
        self.t = 0.0

    def set(self, name, value):
        self.f.setReal([self.vr[name]], [float(value)])

    def get(self, *names):
        return self.f.getReal([self.vr[n] for n in names])

    def step(self, h):
        self.f.doStep(currentCommunicationPoint=self.t, communicationStepSize=h)
        self.t += h

    def errors(self):
        return [m for s, m in self.messages if s >= 2]

    def close(self):
        self.f.terminate()
        self.f.freeInstance()
