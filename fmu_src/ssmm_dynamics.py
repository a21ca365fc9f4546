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
import numpy as np  # noqa: E402
from pythonfmu import Fmi2Causality, Integer, Real, String  # noqa: E402
from pythonfmu.enums import Fmi2Status  # noqa: E402

plant = _bundle.core("plant")
Terrain = _bundle.core("contact").Terrain
cat262c = _bundle.core("model").cat262c
_simulator = _bundle.core("simulator")
native_step = _bundle.core("native_step")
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
        self.start = None  # the equilibrium the plant starts from (initialise; None: start = given)
        self._terrain_file = None
        self._plane, self._terrain = None, None  # last terrain inputs and the Terrain made of them
        self._plane_built = np.full(4, np.nan)  # the same plane, where the compiled step reads it
        for name in _TORQUES:
            self.add(name, Fmi2Causality.input, f"Applied torque of joint {name.split('.')[0]}", unit="N.m")
        for name, start in zip(_TERRAIN, (0.0, 0.0, 1.0, 0.0)):  # the contact outputs follow them
            what = "offset rho of the ground plane n.P = rho" if name.endswith("offset") else \
                f"{name[-1]} component of the ground plane normal (normalised if not unit, zero refused)"
            self.add(name, Fmi2Causality.input, f"Terrain: {what}", start, marks_stale=True,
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
        self.add("start", Fmi2Causality.parameter,
                 "Initial state: equilibrium (at rest on the terrain under the machine at initial.position.x/y "
                 "and initial.yaw, solved at initialisation: height, roll, pitch, tyre deflections) or given "
                 "(the initial.* pose with undeflected tyres: the thesis's drop from 0.95 m); empty: the "
                 "parameter file's", "", String)
        self.add("terrain_file", Fmi2Causality.parameter,
                 "Piecewise terrain file (TOML [[plane]] tables); empty: the terrain inputs", "", String)
        self.add("terrain", Fmi2Causality.parameter,
                 "Piecewise terrain as text, the terrain_file format (TOML [[plane]] tables); "
                 "takes precedence over terrain_file; empty: terrain_file or the terrain inputs", "", String)
        self._joints = plant.state_outputs(_MACHINE)  # output name -> index in y
        for o in _OUTPUTS:
            # joint angles and rates are copied from the state after each step (the master asks
            # for them every step); the others are computed when first read (update_outputs)
            kind, start = (Integer, 0) if o.kind == "Integer" else (Real, 0.0)
            # step results, except that the contact forces (and the specific force they cause) at
            # an instant depend on the terrain plane given for that instant (direct feedthrough)
            self.add(o.name, Fmi2Causality.output, o.description, start, kind, lazy=o.name not in self._joints,
                     unit=o.unit if kind is Real else None,
                     depends_on=_TERRAIN if _ON_TERRAIN(o.name) else [])

    # -- life cycle --------------------------------------------------------------------------
    def initialise(self):
        p = plant.parameters_from_values(self.values, _MACHINE)
        self._terrain_file = plant.terrain_from_values(self.values)
        # the start is solved here, at fmi2ExitInitializationMode, on the terrain given by then
        # (terrain or terrain_file, else the terrain inputs' values), before the compiled step
        # is bound to the simulator's state
        sim, start = plant.build_plant(p, self._terrain_file or self._input_terrain())
        self.start = start
        if start is not None and not start.found:
            self.log(f"{self.instance_name}: {start.message}", Fmi2Status.warning)
        if len(sim.model.arm_bodies) != _N_ARM or len(sim.model.wheel_bodies) != 4:
            raise ValueError(f"parameter_file describes {len(sim.model.arm_bodies)} arm joints and "
                             f"{len(sim.model.wheel_bodies)} wheels; this FMU has {_N_ARM} and 4")
        self.sim = sim
        self._outputs = plant.PlantOutputs(sim)
        self._bind()
        self._write_joints()
        self.mark_stale()

    def _bind(self):
        """Where a step reads and writes the buffer of values: the torques (a view), the joint
        outputs' slots and state indices, the other outputs' slots and their indices in
        PlantOutputs.values(); and the context of the compiled step and output update
        (native_step), updated in place."""
        reals, slot = self.values.freeze(), self.values.slot
        self._reals, self._tau = reals, self.values.view(_TORQUES)
        self._joint_slots = np.array([slot[n] for n in self._joints], dtype=np.int64)  # also numpy indices
        self._joint_y = np.array(list(self._joints.values()), dtype=np.int64)
        lazy = [o for o in _OUTPUTS if o.name not in self._joints]
        self._clock = np.array([self.sim.t])  # the simulator's time, advanced by either path
        self._out_slots = np.array([slot[o.name] for o in lazy], dtype=np.int64)
        self._out_index = np.array([o.slot for o in lazy], dtype=np.int64)
        self._out_integer = np.array([o.kind == "Integer" for o in lazy], dtype=np.int64)  # stored truncated
        ctx = native_step.plant_context(
            self.sim, self._outputs, self._out_slots, self._out_index, self._out_integer,
            reals=reals, stale=self._stale, tau_slot=slot[_TORQUES[0]], joint_slots=self._joint_slots,
            joint_y=self._joint_y, terrain_slot=slot[_TERRAIN[0]],
            plane=None if self._terrain_file is not None else self._plane_built, clock=self._clock)
        if getattr(self, "_ctx", None) is None:
            self._ctx = ctx
        else:
            self._ctx[:] = ctx  # in place: the native loader holds its address

    def native_model(self):
        return (native_step.simulator_step(self.sim.integrator).address,
                native_step.plant_outputs_refresh().address, self._ctx)

    def _write_joints(self):
        self._reals[self._joint_slots] = self.sim.y[self._joint_y]

    def _follow_terrain_inputs(self):
        """Give the simulator the terrain of the inputs now (unless terrain_file fixes it)."""
        if self._terrain_file is None:
            terrain = self._input_terrain()
            if terrain is not self.sim.terrain:
                self.sim.set_terrain(terrain)
                native_step.point_at_simulator(self._ctx, self.sim)

    def update_outputs(self):
        """The outputs at the current state and terrain (one compiled evaluation; the native
        loader runs the same computation, native_step.plant_outputs_refresh, when it can)."""
        if self._outputs is None:
            return  # before initialisation: the start values
        self._follow_terrain_inputs()  # the plane the inputs give now
        values = self._outputs.values()[self._out_index]
        values[self._out_integer != 0] = np.trunc(values[self._out_integer != 0])
        self._reals[self._out_slots] = values

    def _input_terrain(self):
        plane = tuple(self.values[name] for name in _TERRAIN)
        if plane != self._plane:  # rebuild (and re-check) only when the inputs change
            try:
                self._terrain = plant.terrain_from_inputs(plane[:3], plane[3])
            except ValueError as exc:
                raise ValueError(f"input 'terrain.normal' {exc}") from None
            self._plane = plane
            self._plane_built[:] = plane  # the compiled step takes over while the inputs stay
        return self._terrain

    def step(self, current_time, step_size):
        """The step in Python: the compiled one (native_step.simulator_step, the same
        computation) refused it, or the FMU runs without the native loader."""
        try:
            self._follow_terrain_inputs()
            self.sim.t = float(self._clock[0])
            self.sim.advance(step_size, self._tau)
        except ValueError as exc:  # a non-finite input: name it
            return self.finite_inputs(_TORQUES + _TERRAIN) or str(exc)
        except SimulationError as exc:
            return f"plant {exc}"
        self._clock[0] = self.sim.t
        self._write_joints()
        self.mark_stale()
        return None

    def release(self):
        self.sim = self._outputs = None

    # -- FMU state ---------------------------------------------------------------------------
    def internal_state(self):
        if self.sim is None:
            return None
        self.sim.t = float(self._clock[0])
        t, y, terrain = self.sim.get_state()
        return {"t": t, "y": y.tolist(), "terrain": terrain.planes.tolist()}

    def restore_internal_state(self, state):
        if state is None:
            return
        self.sim.set_state((state["t"], state["y"], Terrain(state["terrain"])))
        self._plane = None  # the next step rebuilds the terrain if the inputs give another plane
        self._plane_built[:] = np.nan
        self._bind()
