"""The architecture as the layout shows it: imports point one way, down the chain
model and physics (ssmm_core) -> FMU adapters (fmu_src) -> harness: FMU build and scenarios ->
co-simulation -> results -> studies -> the CLI. A structural check of the source (ast), not of
behaviour: it fails when a module imports from a layer above its own."""
import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: layer of each group of modules; a module may import its own group and lower layers only
LAYERS = {
    "ssmm_core": 0,
    "fmu_src": 1,
    "harness.fmu": 2,
    "harness.scenarios": 2,
    "harness.cosim": 3,
    "harness.results": 4,
    "harness.studies": 5,
    "harness.cli": 6,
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
            yield node.lineno, module
            for alias in node.names:  # "from harness import cosim" imports harness.cosim
                yield node.lineno, f"{module}.{alias.name}"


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


def test_the_check_sees_an_upward_import():
    """The check itself: a co-simulation module importing a study, relatively or not, is upward."""
    probe = REPO / "harness" / "cosim" / "probe.py"
    for text in ("from harness.studies import regress\n", "from ..studies import regress\n"):
        imported = [m for _, m in _imports(probe, text)]
        assert "harness.studies.regress" in imported
    assert LAYERS[_group("harness.studies.regress")] > LAYERS[_group(_module_name(probe))]
