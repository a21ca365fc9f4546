"""FMU: the SSMM plant (thesis ch. 2-3): floating-base ABA, compliant terrain contact, fixed-step integration.

Thin pythonfmu wrapper around ``ssmm_core.plant``: inputs are the wheel and arm torques and the
terrain plane, parameters configure the machine, outputs are those of
``ssmm_core.plant.output_table`` (evaluated at the end of each step: no direct feedthrough).
The plant integrates internally with fixed steps of ``internal_step`` (semi-implicit Euler, the
default, or RK4: parameter ``integrator``; a communication step that is not a multiple is split into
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
SimulationError = _simulator.SimulationError

_MACHINE = cat262c()
_N_ARM = len(_MACHINE.arm_bodies)
_OUTPUTS = plant.output_table(_MACHINE)  # name, unit, description, slot, FMI type of each output

_TORQUES = [f"wheel[{k}].torque" for k in range(1, 5)] + [f"arm[{k}].torque" for k in range(1, _N_ARM + 1)]
_TERRAIN = ["terrain.normal.x", "terrain.normal.y", "terrain.normal.z", "terrain.offset"]
_PARAMETERS = plant.fmu_parameters(_MACHINE)
_FORCE_PARTS = ("force", "contact.", "imu.specific_force")


def _ON_TERRAIN(name):
    """Whether an output depends on the terrain inputs at the same instant (contact forces)."""
    return any(part in name for part in _FORCE_PARTS)  # name -> (unit, start, description, field)


class SsmmDynamics(SsmmSlave):
    """Skid-steer mobile manipulator plant (Cat 262C by default)."""

    description = "SSMM plant: spatial-vector floating-base dynamics with compliant terrain contact"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.sim = self._outputs = None  # built by initialise() from the parameters
        self._terrain_file = None
        self._plane, self._terrain = None, None  # last terrain inputs and the Terrain made of them
        for name in _TORQUES:
            self.add(name, Fmi2Causality.input, f"Applied torque of joint {name.split('.')[0]}", unit="N.m")
        for name, start in zip(_TERRAIN, (0.0, 0.0, 1.0, 0.0)):
            what = "offset rho of the ground plane n.P = rho" if name.endswith("offset") else \
                f"{name[-1]} component of the ground plane normal (normalised if not unit, zero refused)"
            self.add(name, Fmi2Causality.input, f"Terrain: {what}", start, on_set=self._terrain_set,
                     unit="m" if name.endswith("offset") else "1")
        self.add("contact_points_per_wheel", Fmi2Causality.parameter,
                 "Contact points on each wheel rim N_cp (>= 3), plus one at the centre", 32, Integer)
        for name, (unit, start, descr, _) in _PARAMETERS.items():
            self.add(name, Fmi2Causality.parameter, descr, start, unit=unit)
        self.add("integrator", Fmi2Causality.parameter,
                 "Internal integrator: euler (semi-implicit Euler, 1 evaluation a step, first order; the "
                 "default) or rk4 (classical Runge-Kutta, 4 evaluations a step)", _simulator.DEFAULT_INTEGRATOR, String)
        self.add("parameter_file", Fmi2Causality.parameter, "Machine parameter file (TOML); empty: built-in Cat 262C", "", String)
        self.add("contact_layout", Fmi2Causality.parameter,
                 "Rim contact points across the tyre: mid-plane (y = 0, left/right symmetric) or "
                 "thesis-script (y = +w/2 on every wheel, as appendix A.3 writes it); empty: the parameter file's",
                 "", String)
        self.add("terrain_file", Fmi2Causality.parameter,
                 "Piecewise terrain file (TOML [[plane]] tables); empty: the terrain inputs", "", String)
        self.add("terrain", Fmi2Causality.parameter,
                 "Piecewise terrain as text, the terrain_file format (TOML [[plane]] tables); "
                 "takes precedence over terrain_file; empty: terrain_file or the terrain inputs", "", String)
        self._stale = False  # outputs are computed when first asked for after a step
        joints = plant.state_outputs(_MACHINE)  # output name -> index in y
        self._lazy = set()  # value references of the outputs computed by refresh()
        for o in _OUTPUTS:
            # joint angles and rates are read from the state (the master asks for them every step);
            # the others from self.values, brought up to date by get_real / get_integer (refresh)
            getter = self._joint_getter(o.name, joints[o.name]) if o.name in joints else None
            kind, start = (Integer, 0) if o.kind == "Integer" else (Real, 0.0)
            # step results, except that the contact forces (and the specific force they cause) at
            # an instant depend on the terrain plane given for that instant (direct feedthrough)
            vr = self.add(o.name, Fmi2Causality.output, o.description, start, kind, getter=getter,
                          unit=o.unit if kind is Real else None,
                          depends_on=_TERRAIN if _ON_TERRAIN(o.name) else [])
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

    def _terrain_set(self):
        self._stale = True  # the contact outputs at this instant follow the new plane (refresh)

    def refresh(self):
        if self._stale and self._outputs is not None:
            if self._terrain_file is None:  # the plane the inputs give now
                self.sim.set_terrain(self._input_terrain())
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
