"""The API reference covers what the guides name: every ``ssmm_core.…``/``harness.…`` module or
name written in docs/*.md, and every public name of the ``ssmm_core`` facade, is documented by one
of docs/api.md's ``automodule`` directives. A behaviour check of the docs (fast: it reads
docs/api.md and imports the modules, it does not build the site): it fails when a guide names a
module or function the reference leaves out, when a name in the guides no longer exists, or when
a documented name has no docstring (autodoc, ``undoc-members`` off, would skip it)."""
import ast
import importlib
import inspect
import os
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"

#: a dotted name of the project in the docs' text (code spans, code blocks and prose alike)
DOTTED = re.compile(r"\b(?:ssmm_core|harness)(?:\.[A-Za-z_][A-Za-z0-9_]*)+")
#: an automodule directive of docs/api.md and the option lines under it
AUTOMODULE = re.compile(r"^\.\. automodule:: *(\S+)\n((?:[ \t]+:[^\n]*\n)*)", re.M)


def reference_modules():
    """docs/api.md's automodule directives: module name -> True when it documents its members."""
    text = (DOCS / "api.md").read_text(encoding="utf-8")
    return {m.group(1): ":no-members:" not in m.group(2) for m in AUTOMODULE.finditer(text)}


def guide_names():
    """Every dotted project name the guides write: name -> first 'page.md:line' naming it."""
    names = {}
    for page in sorted(DOCS.glob("*.md")):
        for number, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
            for name in DOTTED.findall(line):
                names.setdefault(name, f"{page.name}:{number}")
    return names


def split_module(name):
    """(the longest importable module prefix of ``name``, the attribute path after it)."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            return importlib.import_module(".".join(parts[:cut])), parts[cut:]
        except ModuleNotFoundError:
            continue
    raise AssertionError(f"{name}: no importable module")


def attribute_documented(module, name):
    """Whether autodoc's automodule (members, no undoc-members) documents ``module.name``."""
    if name.startswith("_") or not hasattr(module, name):
        return False
    obj = getattr(module, name)
    if hasattr(module, "__all__"):
        return name in module.__all__
    if inspect.isclass(obj) or inspect.isroutine(obj):
        return getattr(obj, "__module__", None) == module.__name__ and bool(inspect.getdoc(obj))
    return name in data_documented(module)


def data_documented(module):
    """Module-level names with a ``#:`` comment above their assignment or a string after it:
    the data autodoc's source analyzer documents."""
    source = inspect.getsource(module)
    lines = source.splitlines()
    body = ast.parse(source).body
    names = set()
    for i, node in enumerate(body):
        targets = (node.targets if isinstance(node, ast.Assign)
                   else [node.target] if isinstance(node, ast.AnnAssign) else [])
        after = body[i + 1] if i + 1 < len(body) else None
        if (lines[node.lineno - 2].lstrip().startswith("#:") if node.lineno > 1 else False) or (
                isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            names.update(t.id for t in targets if isinstance(t, ast.Name))
    return names


def documented(name, modules):
    """Why ``name`` is not in the reference, or None when it is."""
    module, path = split_module(name)
    if not path:
        ok = module.__name__ in modules or any(m.startswith(module.__name__ + ".") for m in modules)
        return None if ok else "module without an automodule (nor one of a submodule)"
    obj = module
    for part in path:
        if not hasattr(obj, part):
            return f"{obj.__name__ if inspect.ismodule(obj) else obj!r} has no {part!r}"
        obj = getattr(obj, part)
    # a name is documented where it is defined: a facade's or package's re-export at its home
    home = getattr(getattr(module, path[0]), "__module__", None)
    for where in dict.fromkeys([module.__name__, home]):
        if where and modules.get(where) and attribute_documented(importlib.import_module(where),
                                                                   path[0]):
            if len(path) == 1 or bool(inspect.getdoc(obj)):
                return None
    return "not documented by an automodule of docs/api.md"


def test_api_reference_modules_import():
    """Behaviour: every module the reference documents imports (autodoc would warn, -W fails)."""
    modules = reference_modules()
    assert len(modules) > 20, "docs/api.md: automodule directives not found"
    for name in modules:
        importlib.import_module(name)


@pytest.mark.parametrize("name,where", sorted(guide_names().items()))
def test_guide_names_in_reference(name, where):
    """Behaviour: a module or name a guide writes is in the API reference."""
    problem = documented(name, reference_modules())
    assert problem is None, f"{where}: {name}: {problem}"


def test_facade_names_in_reference():
    """Behaviour: every public name of ``from ssmm_core import …`` is in the API reference."""
    import ssmm_core
    modules = reference_modules()
    missing = [f"ssmm_core.{name}: {problem}" for name in ssmm_core.__all__
               if (problem := documented(f"ssmm_core.{name}", modules))]
    assert not missing, "; ".join(missing)


def test_checker_rejects_what_is_missing():
    """Behaviour of the check itself: a name that does not exist, a private name and a module
    the reference leaves out are reported, not passed."""
    modules = reference_modules()
    assert documented("ssmm_core.engine.dynamics.no_such_function", modules)
    assert documented("ssmm_core.engine.dynamics._check_data", modules)
    without = {m: v for m, v in modules.items() if m != "ssmm_core.engine.dynamics"}
    assert documented("ssmm_core.engine.dynamics.aba", without)
    assert documented("ssmm_core.engine.dynamics", without)


def test_layers_figure_is_its_script_output():
    """Guards against change: docs/figures/layers.svg is what docs/figures/layers.py writes (the
    diagram is edited in the script's table, and a hand edit of the SVG would be lost)."""
    import runpy
    svg = runpy.run_path(str(DOCS / "figures" / "layers.py"))["svg"]()
    assert (DOCS / "figures" / "layers.svg").read_text(encoding="utf-8") == svg, \
        "docs/figures/layers.svg is stale: run python docs/figures/layers.py"


def test_layers_figure_matches_the_enforced_layers():
    """Behaviour: the diagram shows the packages tests/test_layout.py enforces, in its order
    (a package drawn above another is in the same or a higher layer)."""
    import runpy
    drawn = [name for _, boxes in runpy.run_path(str(DOCS / "figures" / "layers.py"))["LAYERS"]
             for name, _ in boxes]
    enforced = runpy.run_path(str(REPO / "tests" / "test_layout.py"))["LAYERS"]
    assert sorted(drawn) == sorted(enforced)
    levels = [enforced[name] for name in drawn]
    assert levels == sorted(levels, reverse=True), list(zip(drawn, levels))


def test_figures_exist_and_are_small():
    """Behaviour: every figure a page shows is in docs/ and under 100 kB (committed images are
    small; larger ones are made, not committed), and each is made by a script in docs/figures."""
    shown = {m for page in DOCS.glob("*.md")
             for m in re.findall(r"^```\{figure\} (\S+)", page.read_text(encoding="utf-8"), re.M)}
    assert shown, "no figures found in docs/*.md"
    scripts = "".join(p.read_text(encoding="utf-8") for p in (DOCS / "figures").glob("*.py"))
    for name in shown:
        path = DOCS / name
        assert path.is_file(), f"{name}: missing"
        assert path.stat().st_size < 100_000, f"{name}: {path.stat().st_size} bytes"
        assert path.name in scripts or path.stem + ".py" in os.listdir(path.parent), \
            f"{name}: no script in docs/figures makes it"
