"""The public core API (``from ssmm_core import ...``, Pinocchio-shaped): what it exports, the
machine loader, and the algorithms checked against each other and against the numpy references
of ``ssmm_core.engine.reference``. Each test says which kind of check it is: an independent reference
(another algorithm or implementation) or self-consistency (identities between the public
algorithms, which a shared error could satisfy)."""
import subprocess
import sys

import numpy as np
import pytest

import ssmm_core
from model_helpers import random_state
from ssmm_core import Data, Simulator, aba, contact_forces, crba, kernels, kinematics, load_machine, rnea
from ssmm_core.engine import reference
from ssmm_core.engine.model import cat262c, load_parameters


def test_public_names_resolve_and_do_not_collide_with_kernel_names():
    """Every name of ssmm_core.__all__ resolves; no public kernel has the name of a public API
    function (the kernels take namedtuples or buffers, not a Model and a Data)."""
    for name in ssmm_core.__all__:
        assert getattr(ssmm_core, name) is not None
    kernel_names = {n for n in dir(kernels) if not n.startswith("_")} | set(kernels.__all__)
    assert not set(ssmm_core.__all__) & kernel_names
    assert ssmm_core.aba.__module__ == "ssmm_core.engine.dynamics"
    assert ssmm_core.contact_forces.__module__ == "ssmm_core.engine.contact"
    for name in ("derivative_jacobians", "aba_derivatives"):
        assert getattr(ssmm_core, name).__module__ == "ssmm_core.engine.derivatives", name


def test_importing_a_module_without_kernels_does_not_import_them():
    """The exports are lazy: importing the drivetrain and arm PID modules imports no dynamics
    kernels (a hydrostatic drive's construction imports them, ~0.1 s, for the interpreter its
    loop's stability limit runs the loop's kernel in)."""
    code = ("import sys, ssmm_core, ssmm_core.components.drivetrain, ssmm_core.components.arm_pid; "
            "print(any(m.startswith('ssmm_core.kernels') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_load_machine_by_name_and_by_path(tmp_path):
    """load_machine("cat262c") and load_machine(<path of the same file>) build cat262c()."""
    ref = cat262c()
    path = tmp_path / "machine.toml"
    path.write_bytes((ssmm_core.engine.model.resources.files("ssmm_core") / "data/cat262c.toml").read_bytes())
    for model in (load_machine("cat262c"), load_machine(path), load_machine(str(path))):
        assert model.name == ref.name and model.n_joints == ref.n_joints
        for field in ("parent", "inertia", "Xtree", "contact_points", "x0", "q0"):
            assert np.array_equal(getattr(model, field), getattr(ref, field)), field
    assert load_machine("cat262c", n_contact_points=8).n_contact_points == cat262c(8).n_contact_points
    assert load_parameters(path) == load_parameters()
    with pytest.raises(ValueError, match="unknown machine 'nonesuch'.*cat262c"):
        load_machine("nonesuch")


def test_load_machine_builds_every_shipped_file():
    """Each data/<name>.toml loads by its name as from_parameters(load_parameters(path))."""
    folder = ssmm_core.engine.model.resources.files("ssmm_core") / "data"
    names = sorted(f.name[:-5] for f in folder.iterdir() if f.name.endswith(".toml"))
    assert "cat262c" in names
    for name in names:
        model = load_machine(name)
        ref = ssmm_core.engine.model.from_parameters(load_parameters(folder / f"{name}.toml"))
        assert model.name == ref.name and np.array_equal(model.inertia, ref.inertia), name


@pytest.fixture(scope="module")
def machine():
    return load_machine("cat262c")


def _state(model, seed):
    rng = np.random.default_rng(seed)
    x, q, qd = random_state(model, rng)
    return x, q, qd, 500 * rng.normal(size=model.n_joints), 1e3 * rng.normal(size=(model.n_bodies, 6))


def test_aba_matches_the_numpy_reference(machine):
    """Independent reference: aba against reference.forward_dynamics (numpy CRBA + RNEA and a
    dense solve: another algorithm, another implementation)."""
    data = Data(machine)
    for seed in range(5):
        x, q, qd, tau, fext = _state(machine, seed)
        got = np.concatenate(aba(machine, data, x, q, qd, tau, fext))
        want = np.concatenate(reference.forward_dynamics(machine, x, q, qd, tau, fext))
        assert np.abs(got - want).max() < 1e-9 * max(1.0, np.abs(want).max())


def test_rnea_of_aba_gives_back_the_torques(machine):
    """Self-consistency: rnea(aba(tau)) = tau with no base force (two compiled algorithms)."""
    data = Data(machine)
    for seed in range(5):
        x, q, qd, tau, fext = _state(machine, seed)
        a_base, qdd = (v.copy() for v in aba(machine, data, x, q, qd, tau, fext))
        f_base, tau_back = rnea(machine, data, x, q, qd, a_base, qdd, fext)
        scale = np.abs(tau).max() + np.abs(fext).max() + machine.total_mass * 9.81
        assert np.abs(tau_back - tau).max() < 1e-9 * scale
        assert np.abs(f_base).max() < 1e-9 * scale


def test_crba_and_rnea_reproduce_aba(machine):
    """Self-consistency: M(q) [a_base; qdd] + C = [0; tau], with M from crba and C = rnea at zero
    acceleration, for the accelerations of aba."""
    data = Data(machine)
    nj = machine.n_joints
    for seed in range(5):
        x, q, qd, tau, fext = _state(machine, seed)
        acc = np.concatenate(aba(machine, data, x, q, qd, tau, fext))
        C = np.concatenate(rnea(machine, data, x, q, qd, np.zeros(6), np.zeros(nj), fext))
        M = crba(machine, data, q)
        residual = M @ acc + C - np.r_[np.zeros(6), tau]
        assert np.abs(residual).max() < 1e-8 * (np.abs(tau).max() + np.abs(fext).max() + machine.total_mass * 9.81)


def test_kinematics_matches_the_reference_transforms(machine):
    """Independent reference: body poses of kinematics against the products of the numpy
    reference's link transforms (reference.link_transforms)."""
    data = Data(machine)
    x, q, qd, _, _ = _state(machine, 7)
    E0, p0, _ = kinematics(machine, data, x, q, qd)
    Xup = reference.link_transforms(machine, x, q)
    X0 = [Xup[0]]
    for i in range(1, machine.n_bodies):
        X0.append(Xup[i] @ X0[machine.parent[i]])
    for i, X in enumerate(X0):
        E = X[:3, :3]
        np.testing.assert_allclose(E0[i], E, atol=1e-12)
        # X = [[E, 0], [-E r×, E]]: r× = -E^T X[3:, :3]
        rx = -E.T @ X[3:, :3]
        np.testing.assert_allclose(p0[i], [rx[2, 1], rx[0, 2], rx[1, 0]], atol=1e-12)


def test_contact_forces_and_the_simulator_agree(machine):
    """Self-consistency: the contact forces of contact_forces at the Simulator's state are those
    of the Simulator's own derivative (the same compiled law through two entry points; the
    quaternion normalised once more: round-off)."""
    sim = Simulator(machine)
    nj = machine.n_joints
    y = sim.y
    contacts, f_ext, u_dot = contact_forces(machine, Data(machine), y[:13], y[13:13 + nj], y[13 + nj:13 + 2 * nj],
                                            y[13 + 2 * nj:], sim.terrain)
    sim.derivative()
    np.testing.assert_allclose(contacts.normal_force, sim.packed.work.cp_normal, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(u_dot, sim.packed.ydot[13 + 2 * nj:], rtol=1e-12, atol=1e-12)
    assert contacts.total_normal_force > 0


def test_numba_pin_is_the_fmus_and_holds_the_installed_numba():
    """pyproject.toml's numba pin is the FMUs' (harness.fmu.build.REQUIREMENTS) and admits the
    numba these tests run on (README, "Upgrading numba")."""
    import tomllib
    from importlib.metadata import version
    from pathlib import Path

    from harness.fmu import build

    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text(encoding="utf-8"))
    pin = next(d for d in pyproject["project"]["dependencies"] if d.startswith("numba"))
    assert pin in build.REQUIREMENTS
    low, high = (tuple(int(p) for p in bound.lstrip("<>=").split(".")) for bound in pin[len("numba"):].split(","))
    installed = tuple(int(p) for p in version("numba").split(".")[:2])
    assert low <= installed < high, (pin, version("numba"))
