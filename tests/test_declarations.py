"""Each component declares its FMU variables once (issue #32, item 2): its ports, in its own module
(``ssmm_core/components/{plant,drivetrain,arm_pid,signals}.py``, the type ``ports.Port``); the
FMUs' model descriptions, the scenario keys and their checks, and a run's provenance follow.

* ``test_a_parameter_added_to_one_component_file_reaches_everything``: in a copy of the package,
  one parameter is added to one component's file (nothing else is edited); in a subprocess on
  that copy it is in the FMU's model description, the scenario keys (a scenario setting it is
  accepted, a value outside its declared range refused) and provenance's parameter list.
  Independent check of "adding a parameter touches that component's file only".
* ``test_no_component_reads_a_machine_file_at_import``: importing the components in a fresh
  process parses no machine file (the ``ssmm.machine.parse`` audit event, and no ``.toml`` is
  opened); a control parse afterwards is counted. Change guard against Cat module globals.
* ``test_scenario_parameters_are_those_of_the_scenarios_machine``: the scenario keys of a
  six-wheel, two-joint machine are the parameters of its FMUs' model descriptions (names, FMI
  types, units), not the default machine's. Independent check (the model descriptions come
  from the FMU scripts, not from the harness).
"""
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("ssmm_core", "fmu_src", "harness")
_IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc", "build", "_build")

#: component -> (its file, the text the new parameter is inserted before, the inserted line,
#: its FMU script, the scenario table that sets it)
EDITS = {
    "pid": ("ssmm_core/components/arm_pid.py",
            '        parameter("initial_torque", "N.m", "Torque the integral term holds at the start',
            '        parameter("test_gain", "N.m/rad", "A gain added by tests/test_declarations.py", 7.5, '
            "lo=0.0, hi=10.0),\n",
            "ssmm_arm_pid.py", "pid"),
    "drivetrain": ("ssmm_core/components/drivetrain/hydrostatic.py",
                   '        "top_speed": Parameter("m/s", "Hydrostatic: ground speed at accelerator 1',
                   '        "test_gain": Parameter("N.m/rad", "A gain added by tests/test_declarations.py", '
                   "lo=0.0, hi=10.0, fallback=7.5),\n",
                   "ssmm_drivetrain.py", "drivetrain"),
    "plant": ("ssmm_core/components/plant.py",
              '        parameter("contact.mu", "1", "Coulomb friction coefficient of the ground"',
              '        parameter("test_gain", "N.m/rad", "A gain added by tests/test_declarations.py", 7.5, '
              "lo=0.0, hi=10.0),\n",
              "ssmm_dynamics.py", "plant"),
}

_PROBE = textwrap.dedent('''
    import json, sys, zipfile
    from pathlib import Path
    from xml.etree import ElementTree as ET

    from fmpy import read_model_description
    from pythonfmu.builder import get_model_description

    import ssmm_core
    from harness.cosim import provenance
    from harness.fmu import build
    from harness.scenarios import ScenarioError, load_scenario

    script_name, table, name = sys.argv[1:4]
    out = {"core": ssmm_core.__file__, "fmu_src": str(build.FMU_SRC)}
    script = build.FMU_SRC / script_name
    cls, _ = build.load_slave_class(script)
    _, xml = get_model_description(script, "_ssmm_md_declarations", cls.__name__)
    fmu = Path("probe.fmu")  # the model description alone: what fmpy and provenance read
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", ET.tostring(xml, encoding="utf-8"))
    v = {x.name: x for x in read_model_description(str(fmu)).modelVariables}.get(name)
    out["md"] = None if v is None else [v.causality, v.type, v.unit, float(v.start)]
    out["provenance"] = provenance.fmu_record(fmu, {})["parameters"].get(name)
    good = 'duration = "2 s"\\n[joystick]\\ninstants = [0, 1]\\nvalues = [0, 1]\\nlinear = 1.0\\n'
    Path("ok.toml").write_text(good + f"[{table}]\\n{name} = 5.0\\n", encoding="utf-8")
    out["scenario"] = getattr(load_scenario("ok.toml"), table)
    Path("bad.toml").write_text(good + f"[{table}]\\n{name} = 11.0\\n", encoding="utf-8")
    try:
        load_scenario("bad.toml")
        out["refused"] = None
    except ScenarioError as exc:
        out["refused"] = str(exc)
    print(json.dumps(out))
''')


def _tree_digests(root: Path) -> dict:
    """relative path -> bytes of every file of the packages under ``root``."""
    return {str(p.relative_to(root)): p.read_bytes() for pkg in PACKAGES for p in sorted((root / pkg).rglob("*"))
            if p.is_file() and "__pycache__" not in p.parts and p.suffix not in (".pyc", ".nbi", ".nbc")}


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """A copy of the packages (ssmm_core, fmu_src, harness) as they are in this checkout."""
    root = tmp_path_factory.mktemp("pristine")
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, root / pkg, ignore=_IGNORE)
    return root


@pytest.mark.parametrize("component", list(EDITS))
def test_a_parameter_added_to_one_component_file_reaches_everything(component, pristine, tmp_path):
    path, anchor, line, script, table = EDITS[component]
    copy = tmp_path / "repo"
    shutil.copytree(pristine, copy)
    source = (copy / path).read_text(encoding="utf-8")
    assert source.count(anchor) == 1, f"{path}: the anchor of the edit is gone; update EDITS"
    (copy / path).write_text(source.replace(anchor, line + anchor), encoding="utf-8")
    changed = {k for k, v in _tree_digests(copy).items() if _tree_digests(pristine).get(k) != v}
    assert changed == {path}  # one file edited, nothing else

    run = subprocess.run([sys.executable, "-c", _PROBE, script, table, "test_gain"], cwd=copy,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert Path(out["core"]).is_relative_to(copy) and Path(out["fmu_src"]).is_relative_to(copy)
    assert out["md"] == ["parameter", "Real", "N.m/rad", 7.5]  # the FMU's model description
    assert out["provenance"] == 7.5  # provenance's parameter list (the FMU's start value)
    assert out["scenario"] == {"test_gain": 5.0}  # a scenario key, checked ...
    assert out["refused"] is not None and "test_gain must be in [0, 10]" in out["refused"]  # ... by its range


def test_the_unedited_copy_has_no_such_parameter(pristine, tmp_path):
    """Control for the test above: without the edit, the scenario key is refused."""
    copy = tmp_path / "repo"
    shutil.copytree(pristine, copy)
    probe = textwrap.dedent('''
        from harness.scenarios import parameters
        print(sorted(c for c, table in parameters().items() if "test_gain" in table))
    ''')
    run = subprocess.run([sys.executable, "-c", probe], cwd=copy, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.strip() == "[]"


def test_no_component_reads_a_machine_file_at_import():
    probe = textwrap.dedent('''
        import sys
        events = []

        def hook(event, args):
            if event == "ssmm.machine.parse" or (event == "open" and str(args[0]).endswith(".toml")):
                events.append(event)

        sys.addaudithook(hook)
        import ssmm_core.components.ports, ssmm_core.components.drivetrain, ssmm_core.components.arm_pid
        import ssmm_core.components.plant, ssmm_core.components.signals, ssmm_core.components.native_step
        at_import = len(events)
        from ssmm_core.engine.model import load_parameters
        load_parameters()  # the control: a machine file read is counted
        print(at_import, len(events))
    ''')
    run = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    at_import, after = map(int, run.stdout.split())
    assert at_import == 0
    assert after >= 1


def test_scenario_parameters_are_those_of_the_scenarios_machine(monkeypatch, tmp_path):
    pytest.importorskip("pythonfmu")
    fmpy = pytest.importorskip("fmpy")
    from pythonfmu.builder import get_model_description

    from harness import scenarios
    from harness.fmu import build
    from ssmm_core.parsers import machine as machines

    m = machines.load("six_wheel_loader")
    table = scenarios.parameters(m)
    monkeypatch.setattr(machines, "in_resources", lambda resources: m)
    for component, script_name in (("plant", "ssmm_dynamics.py"), ("drivetrain", "ssmm_drivetrain.py"),
                                   ("pid", "ssmm_arm_pid.py")):
        script = build.FMU_SRC / script_name
        cls, _ = build.load_slave_class(script)
        _, xml = get_model_description(script, f"_ssmm_md_decl_{component}", cls.__name__)
        path = tmp_path / f"{component}.xml"
        path.write_bytes(ET.tostring(xml, encoding="utf-8"))
        variables = {v.name: v for v in fmpy.read_model_description(str(path)).modelVariables
                     if v.causality == "parameter"}
        assert list(table[component]) == list(variables), component
        for name, v in variables.items():
            assert table[component][name].kind == v.type, (component, name)
            assert v.type != "Real" or table[component][name].unit == v.unit, (component, name)
    assert "initial_torque[6]" in table["drivetrain"] and "initial.arm[2].angle" in table["plant"]
    assert "initial_torque[5]" not in scenarios.parameters("cat262c")["drivetrain"]
    # the default machine's table is the Cat 262C's, a scenario's is its machine's
    assert scenarios.parameter("pid", "torque_limit", m).lo == 0.0
    assert m.pid_parameters(1)["torque_limit"][1] != machines.load(None).pid_parameters(1)["torque_limit"][1]
