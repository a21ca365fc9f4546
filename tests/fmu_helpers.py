"""Shared FMU test fixtures: the three FMUs built fresh once per session, and an instance
wrapper around fmpy's FMU2Slave that captures the FMU's log messages."""
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from harness import build
from harness.master import capturing_callbacks

SCRIPTS = {"drivetrain": "ssmm_drivetrain.py", "pid": "ssmm_arm_pid.py", "dynamics": "ssmm_dynamics.py"}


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


class Instance:
    """An FMU2Slave with a capturing logger."""

    def __init__(self, fmu, name, params=None, booleans=None, integers=None):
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
