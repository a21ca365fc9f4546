"""FMU: the SSMM plant (thesis ch. 2-3): floating-base ABA, compliant terrain contact, RK4.

Thin pythonfmu wrapper around ``ssmm_core.plant``: inputs are the wheel and arm torques and the
terrain plane, parameters configure the machine, outputs are those of
``ssmm_core.plant.plant_outputs`` (evaluated at the end of each step: no direct feedthrough).
The plant integrates internally with fixed steps of ``internal_step`` (RK4 or semi-implicit
Euler, parameter ``integrator``; a communication step that is not a multiple is split into
equal steps no longer than it).
"""
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # this FMU's resources folder
from _fmu_bundle import Bundle  # noqa: E402 - standard library only: runs before any other import

_bundle = Bundle(__file__)  # the Python environment first, then this FMU's own code (_fmu_bundle)
SsmmSlave = _bundle.slave_base().SsmmSlave
from pythonfmu import Fmi2Causality, Integer, Real, String  # noqa: E402

plant = _bundle.core("plant")
Terrain = _bundle.core("contact").Terrain
cat262c = _bundle.core("model").cat262c
_simulator = _bundle.core("simulator")
SimulationError, StateLayout = _simulator.SimulationError, _simulator.StateLayout

_MACHINE = cat262c()
_N_ARM = len(_MACHINE.arm_bodies)
_OUTPUTS = plant.output_names(_MACHINE)
_WHEELS = ("front-right", "rear-right", "front-left", "rear-left")

_TORQUES = [f"wheel[{k}].torque" for k in range(1, 5)] + [f"arm[{k}].torque" for k in range(1, _N_ARM + 1)]
_TERRAIN = ["terrain.normal.x", "terrain.normal.y", "terrain.normal.z", "terrain.offset"]
_PARAMETERS = plant.fmu_parameters(_MACHINE)  # name -> (unit, start, description, field)


def _output_description(name):
    part, _, quantity = name.partition(".")
    if part.startswith("wheel["):
        return f"{quantity.replace('_', ' ')} of the {_WHEELS[int(part[6]) - 1]} wheel"
    return f"{part} {quantity.replace('_', ' ').replace('.', ' ')}".strip()


class SsmmDynamics(SsmmSlave):
    """Skid-steer mobile manipulator plant (Cat 262C by default)."""

    description = "SSMM plant: spatial-vector floating-base dynamics with compliant terrain contact"

    FMI_UNITS = {**{n: "N.m" for n in _TORQUES}, "terrain.normal.x": "1", "terrain.normal.y": "1",
                 "terrain.normal.z": "1", "terrain.offset": "m",
                 **{n: v[0] for n, v in _PARAMETERS.items()},
                 **{n: plant.output_unit(n) for n in _OUTPUTS if plant.output_unit(n)}}
    FMI_OUTPUT_DEPENDENCIES = {n: [] for n in _OUTPUTS}  # outputs are step results
    FMI_DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 10.0, "stepSize": 1e-3}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.sim = self._outputs = None  # built by initialise() from the parameters
        self._terrain_file = None
        self._plane, self._terrain = None, None  # last terrain inputs and the Terrain made of them
        for name in _TORQUES:
            self.add(name, Fmi2Causality.input, f"Applied torque of joint {name.split('.')[0]}")
        for name, start in zip(_TERRAIN, (0.0, 0.0, 1.0, 0.0)):
            what = "offset rho of the ground plane n.P = rho" if name.endswith("offset") else \
                f"{name[-1]} component of the ground plane normal (normalised if not unit, zero refused)"
            self.add(name, Fmi2Causality.input, f"Terrain: {what}", start)
        self.add("contact_points_per_wheel", Fmi2Causality.parameter,
                 "Contact points on each wheel rim N_cp (>= 3), plus one at the centre", 32, Integer)
        for name, (_, start, descr, _) in _PARAMETERS.items():
            self.add(name, Fmi2Causality.parameter, descr, start)
        self.add("integrator", Fmi2Causality.parameter,
                 "Internal integrator: rk4 (classical Runge-Kutta, 4 evaluations a step) or euler "
                 "(semi-implicit Euler, 1 evaluation a step: about 3x faster, first order)", "rk4", String)
        self.add("parameter_file", Fmi2Causality.parameter, "Machine parameter file (TOML); empty: built-in Cat 262C", "", String)
        self.add("terrain_file", Fmi2Causality.parameter,
                 "Piecewise terrain file (TOML [[plane]] tables); empty: the terrain inputs", "", String)
        self.add("terrain", Fmi2Causality.parameter,
                 "Piecewise terrain as text, the terrain_file format (TOML [[plane]] tables); "
                 "takes precedence over terrain_file; empty: terrain_file or the terrain inputs", "", String)
        self._stale = False  # outputs are computed when first asked for after a step
        layout = StateLayout(_MACHINE)
        joints = {f"{g}[{k}].{q}": layout.joint(b) if q == "angle" else layout.joint_rate(b)  # index in y
                  for g, bodies in (("wheel", _MACHINE.wheel_bodies), ("arm", _MACHINE.arm_bodies))
                  for k, b in enumerate(bodies, 1) for q in ("angle", "rate")}
        self._lazy = set()  # value references of the outputs computed by refresh()
        for name in _OUTPUTS:
            # joint angles and rates are read from the state (the master asks for them every step);
            # the others from self.values, brought up to date by get_real / get_integer (refresh)
            getter = self._joint_getter(name, joints[name]) if name in joints else None
            vr = self.add(name, Fmi2Causality.output, _output_description(name),
                          0 if plant.output_unit(name) is None else 0.0,
                          Integer if plant.output_unit(name) is None else Real, getter=getter)
            if getter is None:
                self._lazy.add(vr)

    # -- life cycle --------------------------------------------------------------------------
    def initialise(self):
        p = plant.parameters_from_values(self.values, _MACHINE)
        self._terrain_file = plant.terrain_from_values(self.values)
        sim = plant.build_simulator(p, self._terrain_file or self._input_terrain())
        if len(sim.model.arm_bodies) != _N_ARM or len(sim.model.wheel_bodies) != 4:
            raise ValueError(f"parameter_file describes {len(sim.model.arm_bodies)} arm joints and "
                             f"{len(sim.model.wheel_bodies)} wheels; this FMU has {_N_ARM} and 4")
        self.sim = sim
        self._outputs = plant.PlantOutputs(sim)
        self._outputs.update(self.values)

    def _refresh_for(self, vrs):
        """Compute the outputs once per get call, and only if one of them is asked for."""
        if self._stale and not self._lazy.isdisjoint(vrs):
            self._guard("computing the outputs", self.refresh, None)

    def get_real(self, vrs):
        self._refresh_for(vrs)
        return super().get_real(vrs)

    def get_integer(self, vrs):
        self._refresh_for(vrs)
        return super().get_integer(vrs)

    def _joint_getter(self, name, index):
        def get():
            return float(self.sim.y[index]) if self.sim is not None else self.values[name]
        return get

    def refresh(self):
        if self._stale and self._outputs is not None:
            self._outputs.update(self.values)
            self._stale = False

    def _input_terrain(self):
        plane = tuple(self.values[name] for name in _TERRAIN)
        if plane != self._plane:  # rebuild (and re-check) only when the inputs change
            try:
                self._terrain = plant.terrain_from_inputs(plane[:3], plane[3])
            except ValueError as exc:
                raise ValueError(f"input 'terrain.normal' {exc}") from None
            self._plane = plane
        return self._terrain

    def step(self, current_time, step_size):
        v = self.values
        tau = [v[n] for n in _TORQUES]
        if not all(map(math.isfinite, tau)) or not all(math.isfinite(v[n]) for n in _TERRAIN):
            return self.finite_inputs(_TORQUES + _TERRAIN)
        try:
            self.sim.set_terrain(self._terrain_file or self._input_terrain())
        except ValueError as exc:
            return str(exc)
        try:
            self.sim.advance(step_size, tau)
        except SimulationError as exc:
            return f"plant {exc}"
        self._stale = True
        return None

    def release(self):
        self.sim = self._outputs = None

    # -- FMU state ---------------------------------------------------------------------------
    def internal_state(self):
        if self.sim is None:
            return None
        t, y, terrain = self.sim.get_state()
        return {"t": t, "y": y.tolist(), "terrain": terrain.planes.tolist()}

    def restore_internal_state(self, state):
        if state is None:
            return
        self.sim.set_state((state["t"], state["y"], Terrain(state["terrain"])))
        self._stale = False  # the restored outputs were refreshed when the state was saved
