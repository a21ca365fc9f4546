"""FMU: the SSMM plant (thesis ch. 2-3): floating-base ABA, compliant terrain contact, fixed-step integration.

Thin pythonfmu wrapper around ``ssmm_core.components.plant``: inputs are the wheel and arm torques and the
terrain plane, parameters configure the machine, outputs are those of
``ssmm_core.components.plant.output_table`` (evaluated at the end of each step: no direct feedthrough
except the contact forces' on the terrain inputs), with their directional derivatives by the
inputs (fmi2GetDirectionalDerivative: :meth:`SsmmDynamics.output_jacobian`). Every variable is a port of the machine's
interface object (``ssmm_core.parsers.machine.Machine.plant_ports``) of the machine file the FMU was
built for (``resources/ssmm_machine.toml``, written by ``ssmm build --machine``).
The plant integrates internally with fixed steps of ``internal_step`` (semi-implicit Euler, the
default, RK4 or the linearly implicit Euler: parameter ``integrator``; a communication step that is not a multiple is split into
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
from pythonfmu.enums import Fmi2Status  # noqa: E402

plant = _bundle.core("components.plant")
Terrain = _bundle.core("engine.contact").Terrain
machine_interface = _bundle.core("parsers.machine")
_simulator = _bundle.core("engine.simulator")
native_step = _bundle.core("components.native_step")
SimulationError = _simulator.SimulationError

_TERRAIN = list(machine_interface.TERRAIN_INPUTS)
#: the integrators whose compiled step runs faster on the advance kernel's own code than on the
#: cfunc's copy of it (measured: Euler's 10 ms step 24 -> 15 us; RK4's and implicit_euler's run
#: faster on their copies: 61 against 67 us, 5.0 against 5.9 us; docs/benchmarks.md)
KERNEL_FIRST = ("euler",)


class SsmmDynamics(SsmmSlave):
    """Skid-steer mobile manipulator plant (the machine of its resources' ssmm_machine.toml;
    the Cat 262C by default)."""

    description = "SSMM plant: spatial-vector floating-base dynamics with compliant terrain contact"
    PROVIDES_DIRECTIONAL_DERIVATIVE = True  # output_jacobian: docs/fmu-guide.md, "Directional derivatives"
    #: ``ssmm build`` compiles the steps started as given (no solve; the start solve compiles
    #: nothing: its first kernel calls run interpreted, ssmm_core.engine.equilibrium)
    SPLIT_FIRST_INSTANTIATION = {"start": "given"}
    #: kernel parts ``ssmm build`` compiles in another worker while the first instantiation
    #: compiles the rest (``ssmm_core.kernels.ahead``: the same machine code, a shorter build)
    COMPILED_AHEAD = ("aba_blocked_contracted", "energy", "remember_contact", "plant_readings")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.sim = self._outputs = None  # built by initialise() from the parameters
        self.start = None  # the equilibrium the plant starts from (initialise; None: start = given)
        self._terrain_file = None
        self._plane, self._terrain = None, None  # last terrain inputs and the Terrain made of them
        self._plane_built = np.full(4, np.nan)  # the same plane, where the compiled step reads it
        # the machine this FMU was built for: its interface object declares every variable
        self.machine = machine_interface.in_resources(self.resources)
        self._model = self.machine.model
        self._outputs_table = self.machine.plant_outputs()  # name, unit, description, slot, FMI type
        self._torque_names = self.machine.plant_torque_inputs()
        self._joints = plant.state_outputs(self._model)  # output name -> index in y
        self._parameter_names = []  # filled by port_options: what the initial outputs depend on
        self.add_ports(self.machine.plant_ports())

    def port_options(self, port):
        if port.causality == "input":  # the contact outputs follow the terrain inputs
            return {"marks_stale": port.name in _TERRAIN}
        if port.causality == "parameter":
            self._parameter_names.append(port.name)
        if port.causality == "output":
            # initially: the start solved on the terrain inputs from the parameters; not the
            # torques (the outputs hold the step's torques, none before the first step)
            initial = {"initial_depends_on": [*_TERRAIN, *self._parameter_names]}
            # joint angles and rates are copied from the state after each step (the master asks
            # for them every step); the others are computed when first read (update_outputs);
            # step results, except that the contact forces (and the specific force they cause) at
            # an instant depend on the terrain plane given for that instant (direct feedthrough,
            # Port.depends_on)
            return {"lazy": port.name not in self._joints, **initial}
        return {}

    # -- life cycle --------------------------------------------------------------------------
    def initialise(self):
        p = plant.parameters_from_values(self.values, self._model)
        self._terrain_file = plant.terrain_from_values(self.values)
        # the start is the host's (start_state, solved once before the run) or solved here, at
        # fmi2ExitInitializationMode, on the terrain given by then (terrain or terrain_file, else
        # the terrain inputs' values), before the compiled step is bound to the simulator's state
        sim, start = plant.build_plant(p, self.machine.plant_machine(self.values),
                                       self._terrain_file or self._input_terrain(),
                                       plant.parse_start_state(self.values.get("start_state", "")))
        self.start = start
        if start is not None and not start.found:
            self.log(f"{self.instance_name}: {start.message}", Fmi2Status.warning)
        n_arm, n_wheels = self.machine.n_arm, self.machine.n_wheels
        if len(sim.model.arm_bodies) != n_arm or len(sim.model.wheel_bodies) != n_wheels:
            raise ValueError(f"parameter_file describes {len(sim.model.arm_bodies)} arm joints and "
                             f"{len(sim.model.wheel_bodies)} wheels; this FMU ({self.machine.name}) has "
                             f"{n_arm} and {n_wheels}")
        self.sim = sim
        self._outputs = self.machine.plant_outputs_of(sim)
        self._bind()
        self._write_joints()
        self.mark_stale()

    def _bind(self):
        """Where a step reads and writes the buffer of values: the torques (a view), the joint
        outputs' slots and state indices, the other outputs' slots and their indices in
        PlantOutputs.values(); and the context of the compiled step and output update
        (native_step), updated in place."""
        reals, slot = self.values.freeze(), self.values.slot
        self._reals, self._tau = reals, self.values.view(self._torque_names)
        self._joint_slots = np.array([slot[n] for n in self._joints], dtype=np.int64)  # also numpy indices
        self._joint_y = np.array(list(self._joints.values()), dtype=np.int64)
        lazy = [o for o in self._outputs_table if o.name not in self._joints]
        self._clock = np.array([self.sim.t])  # the simulator's time, advanced by either path
        self._out_slots = np.array([slot[o.name] for o in lazy], dtype=np.int64)
        self._out_index = np.array([o.slot for o in lazy], dtype=np.int64)
        self._out_integer = np.array([o.kind == "Integer" for o in lazy], dtype=np.int64)  # stored truncated
        ctx = native_step.plant_context(
            self.sim, self._outputs, self._out_slots, self._out_index, self._out_integer,
            reals=reals, stale=self._stale, tau_slot=slot[self._torque_names[0]], joint_slots=self._joint_slots,
            joint_y=self._joint_y, terrain_slot=slot[_TERRAIN[0]],
            plane=None if self._terrain_file is not None else self._plane_built, clock=self._clock)
        if getattr(self, "_ctx", None) is None:
            self._ctx = ctx
        else:
            self._ctx[:] = ctx  # in place: the native loader holds its address

    def max_step(self):
        return self.internal_step_bound(self.values["internal_step"])  # a step is split into these

    def native_model(self):
        self._load_kernels()
        grid = self.sim.terrain.grid is not None  # a heightfield: the kernels' other specialisation
        return (native_step.simulator_step(self.sim.integrator, grid).address,
                native_step.plant_outputs_refresh(grid).address, self._ctx)

    def _load_kernels(self):
        """Load the advance kernel (numba's cache) before the compiled step that calls it, for
        the integrators of :data:`KERNEL_FIRST`. A cached cfunc holds its own copy of each
        kernel it calls, and numba's copies of one kernel are the same operations (the same
        results to the bit) but not the same speed: loaded first, the kernel's own code is the
        one the step runs (docs/benchmarks.md, "Where a communication step goes"). The kernel
        runs once on copies of the buffers it advances: nothing of the plant changes."""
        if self.sim.integrator in KERNEL_FIRST:
            fb, ib = self.sim.native_buffers()
            self.sim._advance(fb.copy(), ib, self.sim.terrain.kernel_terrain, self.sim.y.copy(), self.sim.h)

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

    def output_jacobian(self, outputs, inputs):
        """d outputs/d inputs at the current communication point (docs/fmu-guide.md, "Directional
        derivatives"): the terrain inputs' columns from ``plant.output_jacobians`` (exact: the
        contact forces and the specific force; zero while ``terrain_file`` fixes the terrain);
        the torques' columns zero (the outputs hold the torques of the step they end, so a
        torque set now changes none of them: no direct feedthrough), as are the joint outputs'
        rows (states)."""
        if self.sim is None:
            raise ValueError("the plant is not built (fmi2ExitInitializationMode failed or fmi2Terminate was called)")
        self._follow_terrain_inputs()
        row = {o.name: o.slot for o in self._outputs_table}
        J = np.zeros((len(outputs), len(inputs)))
        terrain = [k for k, name in enumerate(inputs) if name in _TERRAIN]
        if not terrain or self._terrain_file is not None:
            return J
        scale = math.sqrt(sum(self.values[name] ** 2 for name in _TERRAIN[:3]))
        _, D = plant.output_jacobians(self._outputs, scale=scale, states=False)
        n_tau = self._model.n_joints
        cols = [n_tau + _TERRAIN.index(inputs[k]) for k in terrain]
        J[:, terrain] = D[np.ix_([row[name] for name in outputs], cols)]
        return J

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
            return self.finite_inputs(self._torque_names + _TERRAIN) or str(exc)
        except SimulationError as exc:  # diverged (docs/using.md): fmi2Error, the state kept
            self._step_is_error()
            return f"plant {exc}"
        self._clock[0] = self.sim.t
        self._write_joints()
        self.mark_stale()
        return None

    def _step_is_error(self):
        """Make the refused step fmi2Error, not pythonfmu's fmi2Discard (the native loader's
        ``ssmm_refuse``; without the loader, a host sees fmi2Discard)."""
        refuse = self._loader_function("ssmm_refuse", None, [])
        if refuse is not None:
            refuse()

    def release(self):
        self.sim = self._outputs = None

    # -- FMU state ---------------------------------------------------------------------------
    def internal_state(self):
        if self.sim is None:
            return None
        self.sim.t = float(self._clock[0])
        t, y, terrain = self.sim.get_state()
        return {"t": t, "y": y.tolist(), "terrain": terrain.planes.tolist(),
                "grid": None if terrain.grid is None else terrain.grid.tolist()}

    def restore_internal_state(self, state):
        if state is None:
            return
        self.sim.set_state((state["t"], state["y"], Terrain(state["terrain"], state.get("grid"))))
        self._plane = None  # the next step rebuilds the terrain if the inputs give another plane
        self._plane_built[:] = np.nan
        self._bind()
