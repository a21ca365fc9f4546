"""The FMUs' ``documentation/index.html``, written from the model description before the build.

The model description itself is written by pythonfmu from ``SsmmSlave.to_xml``
(``fmu_src/_slave_base.py``), completed there from what each variable declared when it was
registered (``fmu_src/_model_description.py``); ``harness.fmu.build`` passes the page to
pythonfmu's ``documentation_folder``. The page omits the guid: the instance it is made from is
not the one whose guid pythonfmu writes.
"""
from __future__ import annotations

import html
import inspect
from xml.etree import ElementTree as ET

__all__ = ["documentation_text", "documentation_html"]


def documentation_text(cls, module_doc: str | None = None) -> str:
    """The plain-text description of a slave: its class and module docstrings."""
    return "\n\n".join(inspect.cleandoc(part) for part in (cls.__doc__, module_doc) if part)


def documentation_html(root: ET.Element, text: str) -> str:
    """A self-contained documentation/index.html from a model description's root element (as
    ``SsmmSlave.to_xml`` returns it) and a plain ``text``: description, capabilities, variables."""
    title = root.get("modelName", "FMU")
    esc = html.escape
    rows = []
    for sv in root.find("ModelVariables").findall("ScalarVariable"):
        typ = next(iter(sv)).tag if len(sv) else ""
        child = sv.find(typ) if typ else None
        start = child.get("start", "") if child is not None else ""
        unit = child.get("unit", "") if child is not None else ""
        rows.append("<tr>" + "".join(f"<td>{esc(x or '')}</td>" for x in (
            sv.get("name"), sv.get("causality"), sv.get("variability"), typ, unit, start,
            sv.get("description"))) + "</tr>")
    cs = root.find("CoSimulation")
    caps = "".join(f"<li>{esc(k)} = {esc(v)}</li>" for k, v in (cs.attrib.items() if cs is not None else ()))
    info = "".join(f"<tr><th>{esc(k)}</th><td>{esc(root.get(k, ''))}</td></tr>" for k in (
        "description", "author", "version", "license", "copyright", "generationTool"))
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top}}</style></head>
<body><h1>{esc(title)}</h1>
<table>{info}</table>
<h2>Description</h2><pre>{esc(text)}</pre>
<h2>Variables</h2>
<table><tr><th>name</th><th>causality</th><th>variability</th><th>type</th><th>unit</th><th>start</th><th>description</th></tr>
{''.join(rows)}</table>
<h2>Co-simulation capabilities</h2><ul>{caps}</ul>
<h2>Running it</h2>
<p>The model runs in CPython (pythonfmu) with the packages of <code>resources/requirements.txt</code>
(e.g. <code>pythonfmu deploy -f FMU</code>). In a host that is not a Python process the native
loader <code>binaries/linux64/&lt;model&gt;.so</code> opens the libpython recorded in
<code>resources/ssmm_fmu.json</code> (override: <code>SSMM_LIBPYTHON</code>=path of
libpython3.X.so.1.0) and finds the packages in the build environment recorded there (override:
<code>SSMM_FMU_SITE_PACKAGES</code>=site-packages folders separated by ':'). What is missing is
reported on stderr and through the FMI logger.</p>
</body></html>
"""
