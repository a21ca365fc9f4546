"""The plant FMU's directional derivatives (fmi2GetDirectionalDerivative, fmi3GetDirectionalDerivative;
docs/fmu-guide.md, "Directional derivatives") and its declared output dependencies, checked with fmpy
against the core's output Jacobian, against finite differences of the FMU's own outputs, and against
a numerical sparsity check of the declared ModelStructure."""
import json
import zipfile
from xml.etree import ElementTree

import numpy as np
import pytest
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from ssmm_core.components import plant
from ssmm_core.engine import reference
from ssmm_core.engine.model import cat262c
from ssmm_core.engine.contact import Terrain
from ssmm_core.engine.simulator import Simulator, StateLayout
from ssmm_core.parsers import machine as machines

from fmu_helpers import Instance, fmus, fmu_dir, fmus3  # noqa: F401 - session fixtures

TERRAIN = list(plant.TERRAIN_INPUTS)
_MODEL = cat262c()
#: a generic point: a tilted plane below the start (m), driving torques (N m; the arm's the static
#: hold at the start angle) for STEPS steps: every wheel in contact, the machine moving
PLANE = {"terrain.normal.x": 0.04, "terrain.normal.y": -0.03, "terrain.normal.z": 1.0, "terrain.offset": 0.003}
TORQUES = {"wheel[1].torque": 400.0, "wheel[2].torque": 300.0, "wheel[3].torque": 400.0, "wheel[4].torque": 300.0,
           "arm[1].torque": float(reference.inverse_dynamics(_MODEL, _MODEL.x0, _MODEL.q0, np.zeros(5), np.zeros(6),
                                                             np.zeros(5))[1][4])}
STEPS, H = 300, 1e-3
#: finite-difference steps of the inputs (the plane: 1e-6 of its unit scale; a torque, N m)
FD_STEP = {**{n: 1e-6 for n in TERRAIN}, **{n: 1e-2 for n in TORQUES}}


def _moving(fmu, name="plant"):
    """A plant instance on the tilted plane, driven STEPS steps: the contact points stick and slide,
    the machine moves (a generic point)."""
    inst = Instance(fmu, name, params=PLANE)
    for k, v in TORQUES.items():
        inst.set(k, v)
    for _ in range(STEPS):
        inst.step(H)
    return inst


def _real(md, causality):
    return [v.name for v in md.modelVariables if v.causality == causality and v.type == "Real"]


def _jacobian(inst, outputs, inputs):
    """The FMU's d outputs/d inputs, one directional derivative per input (unit seed)."""
    vr = inst.vr
    cols = [inst.f.getDirectionalDerivative([vr[o] for o in outputs], [vr[i]], [1.0]) for i in inputs]
    return np.array(cols).T


def _fd(inst, outputs, inputs):
    """Central differences of the FMU's outputs by its inputs at the current instant (set, get; no step)."""
    cols = []
    for name in inputs:
        v0 = inst.get(name)[0]
        h = FD_STEP[name]
        inst.set(name, v0 + h)
        up = np.array(inst.get(*outputs))
        inst.set(name, v0 - h)
        down = np.array(inst.get(*outputs))
        inst.set(name, v0)
        cols.append((up - down) / (2 * h))
    return np.array(cols).T


def test_description_declares_directional_derivatives_and_exact_dependencies(fmus):
    """Behaviour: the plant's modelDescription.xml says providesDirectionalDerivative, each output
    depends on the terrain inputs exactly when it is a contact output (PlantOutputs' feedthrough
    groups), with a dependenciesKind per dependency; the other FMUs provide none; fmpy reads and
    validates every description."""
    md = fmus["dynamics"]["md"]
    assert md.coSimulation.providesDirectionalDerivative
    index = {v.name: i for i, v in enumerate(md.modelVariables)}
    terrain = sorted(index[n] for n in TERRAIN)
    feedthrough = {o.name for o in plant.output_table(machines.load(None).model) if o.group in plant.TERRAIN_FEEDTHROUGH}
    for unknown in md.outputs:
        deps = sorted(md.modelVariables.index(v) for v in unknown.dependencies)
        assert deps == (terrain if unknown.variable.name in feedthrough else []), unknown.variable.name
        assert unknown.dependenciesKind == (["dependent"] * len(deps) if deps else None), unknown.variable.name
    for key, info in fmus.items():
        assert validate_fmu(str(info["path"])) == [], key
        assert (key == "dynamics") == bool(info["md"].coSimulation.providesDirectionalDerivative), key


@pytest.mark.slow
def test_dependencies_match_a_numerical_sparsity_check(fmus):
    """Behaviour (independent of the declaration): at a generic point, an output's finite difference
    by an input (set, get, no step) is non-zero only where the ModelStructure declares the
    dependency, and wherever it declares one for an output that is non-zero there (every wheel's
    forces, the total, the specific force; the base corners and the arm tip are clear of the
    ground when driving: their forces are zero whatever the plane near the point); the directional
    derivatives are zero where it declares none."""
    info = fmus["dynamics"]
    md = info["md"]
    outputs, inputs = _real(md, "output"), _real(md, "input")
    inst = _moving(info)
    try:
        fd = _fd(inst, outputs, inputs)
        dd = _jacobian(inst, outputs, inputs)
        acting = np.array(inst.get(*outputs)) != 0.0
    finally:
        inst.close()
    declared = np.zeros_like(fd, dtype=bool)
    row = {n: i for i, n in enumerate(outputs)}
    for unknown in md.outputs:
        if unknown.variable.name in row:
            for v in unknown.dependencies:
                declared[row[unknown.variable.name], inputs.index(v.name)] = True
    scale = np.abs(fd).max(axis=1, keepdims=True) + 1.0
    numerical = np.abs(fd) > 1e-9 * scale
    undeclared = [(outputs[i], inputs[j]) for i, j in zip(*np.nonzero(numerical & ~declared))]
    assert not undeclared, undeclared[:10]
    unseen = [(outputs[i], inputs[j]) for i, j in zip(*np.nonzero(declared & ~numerical)) if acting[i]]
    assert not unseen, unseen[:10]
    checked = {outputs[i] for i in np.nonzero((declared & numerical).any(axis=1))[0]}
    assert {f"wheel[{k}].normal_force" for k in range(1, 5)} | {"imu.specific_force.z"} <= checked
    assert not dd[~declared].any()


@pytest.mark.slow
def test_directional_derivatives_equal_the_core_and_finite_differences(fmus):
    """Physics: at a generic point the FMU's directional derivatives equal the core's exact output
    Jacobian (plant.output_jacobians at the FMU's own state, read from its serialized FMU state) to
    1e-12, and central differences of the FMU's outputs by its inputs to 1e-6 (relative to each
    output's largest derivative); a combined seed gives the sum of the columns (linearity)."""
    info = fmus["dynamics"]
    outputs, inputs = _real(info["md"], "output"), _real(info["md"], "input")
    inst = _moving(info)
    try:
        dd = _jacobian(inst, outputs, inputs)
        fd = _fd(inst, outputs, inputs)
        seed = np.linspace(0.5, 2.0, len(inputs))
        combined = inst.f.getDirectionalDerivative([inst.vr[o] for o in outputs], [inst.vr[i] for i in inputs],
                                                   list(seed))
        state = json.loads(inst.f.serializeFMUstate(inst.f.getFMUstate()).decode("utf-8"))
    finally:
        inst.close()
    scale = np.abs(fd).max(axis=1, keepdims=True) + 1e-3
    np.testing.assert_array_less(np.abs(dd - fd) / scale, 1e-6)
    np.testing.assert_allclose(combined, dd @ seed, rtol=1e-12, atol=1e-9)
    # the core at the same point: the FMU's state, terrain and the torques it holds
    machine = machines.load(None)
    y = np.array(state["__ssmm_internal_state__"]["y"])
    assert len(y) == StateLayout(machine.model).size
    sim = Simulator(machine.model, Terrain(state["__ssmm_internal_state__"]["terrain"]), h=H, y0=y)
    names = machine.plant_torque_inputs()
    sim.packed.tau[:] = [TORQUES[n] for n in names]
    normal = np.array([PLANE[n] for n in TERRAIN[:3]])
    _, D = plant.output_jacobians(machine.plant_outputs_of(sim), scale=float(np.linalg.norm(normal)), states=False)
    slot = {o.name: o.slot for o in machine.plant_outputs()}
    core = np.zeros_like(dd)
    cols = [len(names) + TERRAIN.index(n) for n in inputs if n in TERRAIN]
    core[:, [inputs.index(n) for n in inputs if n in TERRAIN]] = D[np.ix_([slot[o] for o in outputs], cols)]
    np.testing.assert_allclose(dd, core, rtol=1e-12, atol=1e-12 * np.abs(core).max())


@pytest.mark.slow
def test_step_outputs_tend_to_the_directional_derivatives(fmus):
    """Behaviour (the meaning documented): the change of the outputs one fmi2DoStep of h later, per
    change of an input, tends to the directional derivative as h -> 0: the contact force's by the
    terrain offset to the value at the instant (error shrinking with h), a joint rate's by its torque
    to 0 (the step's effect, ~ h / inertia, vanishes: the state outputs have no direct feedthrough)."""
    info = fmus["dynamics"]
    inst = _moving(info)
    vr = inst.vr
    try:
        saved = inst.f.getFMUstate()
        t0 = inst.t

        def quotient(inp, out, h, d):
            values = []
            for sign in (1.0, -1.0):
                inst.f.setFMUstate(saved)
                inst.t = t0
                v0 = inst.get(inp)[0]
                inst.set(inp, v0 + sign * d)
                inst.step(h)
                values.append(inst.get(out)[0])
                inst.f.setFMUstate(saved)
                inst.t = t0
                inst.set(inp, v0)
            return (values[0] - values[1]) / (2 * d)

        dd = inst.f.getDirectionalDerivative([vr["wheel[1].normal_force"]], [vr["terrain.offset"]], [1.0])[0]
        errors = [abs(quotient("terrain.offset", "wheel[1].normal_force", h, 1e-7) - dd) for h in (1e-4, 1e-5)]
        assert errors[1] < errors[0] / 3 and errors[1] < 0.05 * abs(dd), (dd, errors)
        rate = [quotient("wheel[1].torque", "wheel[1].rate", h, 1.0) for h in (1e-4, 1e-5)]
        zero = inst.f.getDirectionalDerivative([vr["wheel[1].rate"]], [vr["wheel[1].torque"]], [1.0])[0]
        assert zero == 0.0 and abs(rate[1]) < abs(rate[0]) / 5 and rate[0] != 0.0, rate
    finally:
        inst.close()


@pytest.mark.slow
def test_refused_calls_are_one_line_errors(fmus):
    """Behaviour: a directional derivative of an Integer output, by a parameter, or before the
    model is built is refused with fmi2Error and one log line naming the problem."""
    from fmpy.fmi2 import FMU2Slave
    from harness.cosim.master import capturing_callbacks

    info = fmus["dynamics"]
    inst = _moving(info, "refusals")
    try:
        vr = inst.vr
        for unknown, known, what in ((["contact.active_points"], ["terrain.offset"], "not a Real output"),
                                     (["wheel[1].normal_force"], ["contact.mu"], "not a Real input")):
            with pytest.raises(Exception):
                inst.f.getDirectionalDerivative([vr[n] for n in unknown], [vr[n] for n in known], [1.0])
            assert any(what in m and m.count("\n") == 0 for m in inst.errors()), inst.errors()
    finally:
        inst.close()
    md, messages = info["md"], []
    cb = capturing_callbacks(messages)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=info["dir"], modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="early")
    fmu.instantiate(callbacks=cb, loggingOn=True)
    try:
        with pytest.raises(Exception):
            fmu.getDirectionalDerivative([info["vr"]["wheel[1].normal_force"]], [info["vr"]["terrain.offset"]], [1.0])
        assert any("fmi2GetDirectionalDerivative refused" in m and "fmi2ExitInitializationMode" in m
                   for _, m in messages), messages
    finally:
        fmu.freeInstance()


@pytest.mark.slow
def test_fmi3_directional_derivatives_equal_fmi2(fmus, fmus3):
    """Behaviour: the FMI 3.0 plant declares providesDirectionalDerivatives and the same output
    dependencies (by value reference, with their kinds), and fmi3GetDirectionalDerivative at the same
    point gives what fmi2GetDirectionalDerivative gives (the same slave)."""
    info3 = fmus3["dynamics"]
    md3 = info3["md"]
    with zipfile.ZipFile(info3["path"]) as zf:  # fmpy 0.3 reads only FMI 2.0's spelling of the flag
        cs = ElementTree.fromstring(zf.read("modelDescription.xml")).find("CoSimulation")
    assert cs.get("providesDirectionalDerivatives") == "true" and cs.get("providesDirectionalDerivative") is None
    assert validate_fmu(str(info3["path"])) == []
    deps3 = {u.variable.name: sorted(v.name for v in u.dependencies) for u in md3.outputs}
    deps2 = {u.variable.name: sorted(v.name for v in u.dependencies) for u in fmus["dynamics"]["md"].outputs}
    assert deps3 == deps2
    assert all(u.dependenciesKind == ["dependent"] * len(u.dependencies) for u in md3.outputs if u.dependencies)
    outputs, inputs = _real(fmus["dynamics"]["md"], "output"), _real(fmus["dynamics"]["md"], "input")
    two = _moving(fmus["dynamics"], "plant2")
    try:
        expected = _jacobian(two, outputs, inputs)
    finally:
        two.close()
    fmu = FMU3Slave(guid=md3.guid, unzipDirectory=info3["dir"], modelIdentifier=md3.coSimulation.modelIdentifier,
                    instanceName="plant3")
    fmu.instantiate(loggingOn=False)
    vr = info3["vr"]
    try:
        fmu.enterInitializationMode(startTime=0.0)
        fmu.setFloat64([vr[n] for n in PLANE], list(PLANE.values()))
        fmu.exitInitializationMode()
        fmu.setFloat64([vr[n] for n in TORQUES], list(TORQUES.values()))
        t = 0.0
        for _ in range(STEPS):
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
            t += H
        got = np.array([fmu.getDirectionalDerivative([vr[o] for o in outputs], [vr[i]], [1.0]) for i in inputs]).T
    finally:
        fmu.terminate()
        fmu.freeInstance()
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
