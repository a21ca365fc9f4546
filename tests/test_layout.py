"""The architecture as the layout shows it: imports point one way, down the chain
the core (ssmm_core: kernels -> engine -> components -> parsers -> tools -> its facade) -> FMU
adapters (fmu_src) -> harness: FMU build and scenarios -> co-simulation -> results -> studies ->
the CLI; and no import cycle among the core's modules. A structural check of the source (ast),
not of behaviour: it fails when a module imports from a layer above its own, or when the core's
imports (at module level or inside functions) close a cycle."""
import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: layer of each group of modules; a module may import its own group and lower layers only
LAYERS = {
    "ssmm_core.kernels": 0,      # the compiled kernels (numba): buffers in, buffers out
    "ssmm_core.engine": 1,       # spatial algebra, Model/Data, dynamics, contact, integration, equilibrium
    "ssmm_core.components": 2,   # what the FMUs carry: plant, drivetrain, arm PID, signals, native steps
    "ssmm_core.parsers": 3,      # machine sources (TOML, URDF) -> the Machine and its components' ports
    "ssmm_core.tools": 4,        # benchmarks, peers (MuJoCo, Pinocchio), the symbolic package
    "ssmm_core": 5,              # the facade (ssmm_core/__init__.py: lazy re-exports)
    "fmu_src": 6,
    "harness.fmu": 7,
    "harness.scenarios": 7,
    "harness.cosim": 8,
    "harness.results": 9,
    "harness.studies": 10,
    "harness.cli": 11,
}


def _group(module: str):
    """The group of a dotted module name (the longest LAYERS key it starts with), or None."""
    keys = [k for k in LAYERS if module == k or module.startswith(k + ".")]
    return max(keys, key=len) if keys else None


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, text=None):
    """(line, imported module) of every import in a file (or in ``text`` as if it were that
    file), relative imports resolved."""
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8") if text is None else text, str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *(node.module.split(".") if node.module else [])])
            names = [f"{module}.{alias.name}" for alias in node.names]
            # "from ssmm_core import engine" imports the facade's package file, which imports
            # nothing (lazy): the sub-package is what is used; a name of the facade is the facade
            if not (module == "ssmm_core" and all(_is_module(n) for n in names)):
                yield node.lineno, module
            for name in names:  # "from harness import cosim" imports harness.cosim
                yield node.lineno, name


def _is_module(dotted: str) -> bool:
    path = REPO.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


SOURCES = sorted(p for d in ("ssmm_core", "fmu_src", "harness") for p in (REPO / d).rglob("*.py"))


def test_every_source_module_has_a_layer():
    assert SOURCES
    missing = [str(p.relative_to(REPO)) for p in SOURCES
               if _group(_module_name(p)) is None and _module_name(p) != "harness"]
    assert not missing, f"modules outside the layers (add their group to LAYERS): {missing}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(REPO)))
def test_imports_point_down_the_layers(path):
    own = _group(_module_name(path))
    if own is None:
        return
    upward = []
    for line, module in _imports(path):
        other = _group(module)
        if other is None or other == own:
            continue
        if LAYERS[other] >= LAYERS[own]:
            upward.append(f"line {line}: {module} ({other}, layer {LAYERS[other]})")
    assert not upward, f"{own} (layer {LAYERS[own]}) imports from its own layer or above: {upward}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_import_of_our_packages_resolves(path):
    """Every module this file imports from ssmm_core, fmu_src or harness exists (a relative
    import inside a function is only run when the function is: a moved module breaks it
    silently)."""
    missing = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.ImportFrom):
            package = _module_name(path).split(".")
            if path.name != "__init__.py":
                package = package[:-1]
            base = package[:len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *(node.module.split(".") if node.module else [])])
        elif isinstance(node, ast.Import):
            module = node.names[0].name
        else:
            continue
        if module.split(".")[0] in ("ssmm_core", "fmu_src", "harness") and not _is_module(module):
            missing.append(f"line {node.lineno}: {module}")
    assert not missing, f"imports of modules that do not exist: {missing}"


def test_the_check_sees_an_upward_import():
    """The check itself: a co-simulation module importing a study, relatively or not, is upward."""
    probe = REPO / "harness" / "cosim" / "probe.py"
    for text in ("from harness.studies import regress\n", "from ..studies import regress\n"):
        imported = [m for _, m in _imports(probe, text)]
        assert "harness.studies.regress" in imported
    assert LAYERS[_group("harness.studies.regress")] > LAYERS[_group(_module_name(probe))]


def test_every_core_subpackage_has_a_layer():
    """A new sub-package of ssmm_core must be placed in LAYERS (else it would count as the facade)."""
    subpackages = {f"ssmm_core.{p.parent.name}" for p in (REPO / "ssmm_core").glob("*/__init__.py")}
    assert subpackages and subpackages <= set(LAYERS), sorted(subpackages - set(LAYERS))
    flat = sorted(p.name for p in (REPO / "ssmm_core").glob("*.py") if p.name != "__init__.py")
    assert not flat, f"modules at ssmm_core's top level, outside every layer: {flat}"


# --------------------------------------------------------------------------- import cycles

CORE = [p for p in SOURCES if p.parts[len(REPO.parts)] == "ssmm_core"]


def _core_graph(extra=()):
    """module -> the core modules it imports (anywhere in the file, functions included: a lazy
    import closes a cycle as surely at run time), plus ``extra`` (module, imported) edges."""
    modules = {_module_name(p): p for p in CORE}
    graph = {m: set() for m in modules}
    for m, path in modules.items():
        for _, imported in _imports(path):
            while imported and imported not in modules:  # "pkg.module.name" -> "pkg.module"
                imported = imported.rpartition(".")[0]
            if imported and imported != m and imported != "ssmm_core":
                graph[m].add(imported)
    for a, b in extra:
        graph[a].add(b)
    return graph


def _cycles(graph):
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_in_the_core():
    cycles = _cycles(_core_graph())
    assert not cycles, f"import cycles among ssmm_core's modules: {cycles}"


def test_the_check_sees_an_import_cycle():
    """The check itself: the lazy import the model once made of the machine file (model.load_machine
    importing machine, which imports the model) is a cycle."""
    back = ("ssmm_core.engine.model", "ssmm_core.parsers.machine")
    assert any(set(back) <= set(c) for c in _cycles(_core_graph([back])))
