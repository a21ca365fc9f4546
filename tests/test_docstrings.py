"""The Python API's docstrings are numpydoc: every public name of the ``ssmm_core`` facade
(``__all__``, with the public methods and properties of its classes) and of the harness's Python
API (the names ``harness/__init__.py``'s docstring lists) has a Parameters section naming each of
its arguments when it takes any, and a Returns (or Yields) section when it returns a value, as
napoleon (numpy style, docs/conf.py) reads them into the reference's parameter and return fields.
A behaviour check of the docs (fast: it imports and parses, it does not build the site); the
gallery's examples are checked for what sphinx-gallery needs of them."""
import ast
import importlib
import inspect
import re
import runpy
import textwrap
from pathlib import Path

import pytest
from sphinx.ext.napoleon import Config, NumpyDocstring

REPO = Path(__file__).resolve().parents[1]
#: napoleon as docs/conf.py sets it up (numpy style; parameters, returns, attributes as fields)
NAPOLEON = Config(**{key: value for key, value in runpy.run_path(str(REPO / "docs" / "conf.py")).items()
                     if key.startswith("napoleon_")})
#: a role naming a documented object in a docstring
ROLE = re.compile(r":(?:func|class):`~?([\w.]+)`")


def facade_names():
    """``ssmm_core.NAME`` for each name of ``__all__``, and ``ssmm_core.NAME.member`` for each
    public method and property a facade class defines itself."""
    import ssmm_core

    names = []
    for name in ssmm_core.__all__:
        obj = getattr(ssmm_core, name)
        names.append(f"ssmm_core.{name}")
        if inspect.isclass(obj):
            names += [f"ssmm_core.{name}.{member}" for member, value in vars(obj).items()
                      if not member.startswith("_") and _is_code(value)]
    return names


def harness_names():
    """The dotted names ``harness/__init__.py``'s docstring lists as the harness's Python API."""
    import harness

    return list(dict.fromkeys(ROLE.findall(harness.__doc__ or "")))


def _is_code(value):
    return inspect.isroutine(value) or isinstance(value, (property, classmethod, staticmethod))


def resolve(dotted):
    """The object a dotted name names (a module's attribute, or a class's member as defined)."""
    parts = dotted.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for i, part in enumerate(parts[cut:]):
            obj = vars(obj)[part] if inspect.isclass(obj) and i else getattr(obj, part)
        return obj
    raise AssertionError(f"{dotted}: no importable module")


def arguments(obj):
    """The argument names a docstring must describe (without self and cls; * and ** kept)."""
    target = obj.__func__ if isinstance(obj, (classmethod, staticmethod)) else obj
    if isinstance(target, property):
        return []
    try:
        signature = inspect.signature(target)
    except (TypeError, ValueError):  # an exception class: its arguments are its message
        return []
    names = []
    for p in signature.parameters.values():
        if p.name in ("self", "cls"):
            continue
        names.append({p.VAR_POSITIONAL: "*", p.VAR_KEYWORD: "**"}.get(p.kind, "") + p.name)
    return names


def returns_value(obj):
    """Whether a routine returns or yields something other than None (read from its source)."""
    target = obj.__func__ if isinstance(obj, (classmethod, staticmethod)) else obj
    if inspect.isclass(target) or isinstance(target, property):
        return False
    tree = ast.parse(textwrap.dedent(inspect.getsource(target)))
    body = tree.body[0]
    nested = {id(n) for node in ast.walk(body) if node is not body
              and isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
              for n in ast.walk(node)}
    for node in ast.walk(body):
        if id(node) in nested:
            continue
        if isinstance(node, (ast.Yield, ast.YieldFrom)):
            return True
        if isinstance(node, ast.Return) and node.value is not None and not (
                isinstance(node.value, ast.Constant) and node.value.value is None):
            return True
    return False


def fields(doc):
    """napoleon's reading of a docstring: (the names of its parameter fields, and of its
    attributes: a dataclass's fields, whether it has a returns field)."""
    lines = str(NumpyDocstring(inspect.cleandoc(doc), NAPOLEON)).splitlines()
    documented = set()
    for line in lines:
        m = re.match(r":(?:param|ivar) ([^:]+):", line)
        if m:
            for name in m.group(1).replace("\\", "").split(","):
                documented.add(name.strip())
    returned = any(line.startswith((":returns:", ":Returns:", ":Yields:")) for line in lines)
    return documented, returned


def problems(dotted):
    """What the docstring of ``dotted`` lacks, or [] when it is complete."""
    obj = resolve(dotted)
    target = obj.__func__ if isinstance(obj, (classmethod, staticmethod)) else obj
    doc = (target.fget.__doc__ if isinstance(target, property) else target.__doc__) or ""
    if not doc.strip():
        return ["no docstring"]
    documented, returned = fields(doc)
    found = []
    missing = [name for name in arguments(obj) if name not in documented and name.lstrip("*") not in documented]
    if missing:
        found.append(f"Parameters section without {', '.join(missing)}")
    if returns_value(obj) and not returned:
        found.append("no Returns section")
    return found


def test_harness_api_is_listed():
    """Behaviour: harness/__init__.py lists its Python API, each name exists and is in the API
    reference (docs/api.md)."""
    from test_docs_reference import documented, reference_modules

    names = harness_names()
    assert len(names) >= 10, "harness/__init__.py: the API list was not found"
    modules = reference_modules()
    for name in names:
        resolve(name)
        assert documented(name, modules) is None, f"{name}: not in docs/api.md"


@pytest.mark.parametrize("name", facade_names() + harness_names())
def test_public_docstring_is_numpydoc(name):
    """Behaviour: a public name's docstring has the Parameters and Returns sections napoleon
    renders, naming every argument."""
    found = problems(name)
    assert not found, f"{name}: " + "; ".join(found)


def _undocumented(a, b=1):
    """Adds.

    Parameters
    ----------
    a : float
        The first (m).
    """
    return a + b


def _prose_only(a):
    """Returns ``a`` doubled: a and its double, in prose that napoleon leaves as prose."""
    return 2 * a


def test_checker_rejects_what_is_missing():
    """Behaviour of the check itself: a parameter left out, a missing Returns section and prose
    without sections are reported; a routine that returns nothing needs no Returns section."""
    name = f"{__name__}._undocumented"
    assert problems(name) == ["Parameters section without b", "no Returns section"]
    assert problems(f"{__name__}._prose_only") == ["Parameters section without a", "no Returns section"]
    assert not returns_value(test_harness_api_is_listed)


def test_gallery_examples():
    """Behaviour: every examples/*.py has the title sphinx-gallery needs (a docstring opening
    with an underlined heading), and the docs build runs each but those docs/conf.py names as
    not run."""
    conf = runpy.run_path(str(REPO / "docs" / "conf.py"))
    pattern = re.compile(conf["sphinx_gallery_conf"]["filename_pattern"])
    scripts = sorted((REPO / "examples").glob("*.py"))
    assert len(scripts) >= 6
    for script in scripts:
        doc = ast.get_docstring(ast.parse(script.read_text(encoding="utf-8"))) or ""
        title, underline = (doc.splitlines() + ["", ""])[:2]
        assert title and re.fullmatch(r"=+", underline) and len(underline) >= len(title), \
            f"{script.name}:1: the docstring must open with a title underlined with '='"
        runs = bool(pattern.search(str(script)))
        assert runs == (script.name not in conf["GALLERY_NOT_RUN"]), script.name
