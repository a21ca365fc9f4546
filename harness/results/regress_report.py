"""What a regression check says to a CI system: JUnit XML and an HTML page.

Both take the signal checks of :mod:`harness.studies.regress` (objects with ``scenario``,
``signal``, ``passed``, ``fraction``, ``excess``, ``t_worst``, ``message()`` and the arrays ``t``,
``reference``, ``value``, ``lower``, ``upper``). :func:`write_junit`: one ``<testsuite>`` per
scenario, one ``<testcase>`` per signal, a ``<failure>`` saying where the signal left its band and
how far. :func:`write_html`: for every signal that left its band, the reference band and the new
signal overlaid (a PNG embedded in the page), then a table of every signal, its largest
excursion and how much of its band it uses.
"""
from __future__ import annotations

import base64
import html
import io
import xml.etree.ElementTree as ET
from pathlib import Path


def _by_scenario(checks) -> dict:
    out = {}
    for c in checks:
        out.setdefault(c.scenario, []).append(c)
    return out


def write_junit(checks, path, suite="ssmm regress") -> Path:
    """JUnit XML of the checks at ``path`` (classname ``<suite>.<scenario>``, name the signal)."""
    root = ET.Element("testsuites", name=suite, tests=str(len(checks)),
                      failures=str(sum(not c.passed for c in checks)))
    for scenario, group in _by_scenario(checks).items():
        ts = ET.SubElement(root, "testsuite", name=scenario, tests=str(len(group)),
                           failures=str(sum(not c.passed for c in group)), errors="0", skipped="0")
        for c in group:
            case = ET.SubElement(ts, "testcase", classname=f"{suite}.{scenario}", name=c.signal)
            if not c.passed:
                ET.SubElement(case, "failure", message=c.message(), type="OutsideBand").text = c.message()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


def overlay_png(check) -> bytes:
    """The reference's band (shaded), the reference and the new run of one signal, the samples
    outside the band marked: a PNG."""
    from harness.results.plots import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.fill_between(check.t, check.lower, check.upper, color="tab:blue", alpha=0.2, label="band")
    ax.plot(check.t, check.reference, color="tab:blue", lw=1, label="reference")
    ax.plot(check.t, check.value, color="tab:red", lw=1, label="this run")
    outside = (check.value < check.lower) | (check.value > check.upper)
    ax.plot(check.t[outside], check.value[outside], "x", color="tab:red", ms=3, label="outside")
    ax.set(xlabel="time (s)", ylabel=check.signal, title=f"{check.scenario}: {check.signal}")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def band_used(check) -> float:
    """How much of its band the run uses at most, in % (100: on the band's edge; above: outside):
    the run's distance from the reference over the band's distance from it, on that side."""
    import numpy as np

    up, down = check.upper - check.reference, check.reference - check.lower
    above = np.divide(check.value - check.reference, up, out=np.zeros_like(up), where=up > 0)
    below = np.divide(check.reference - check.value, down, out=np.zeros_like(down), where=down > 0)
    return 100.0 * float(max(above.max(initial=0.0), below.max(initial=0.0)))


def write_html(checks, out_dir, title="Regression check") -> Path:
    """``out_dir/index.html``: the overlays of the signals that left their band, then the table."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bad = [c for c in checks if not c.passed]
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:2px 8px}td.num{text-align:right}.fail{color:#b00}"
             "</style></head><body>", f"<h1>{html.escape(title)}</h1>",
             f"<p>{len(checks) - len(bad)} of {len(checks)} signals within their bands; {len(bad)} left them.</p>"]
    if bad:
        parts.append("<h2>Signals outside their band</h2>")
    for c in bad:
        png = base64.b64encode(overlay_png(c)).decode("ascii")
        parts += [f"<h3 id='{html.escape(c.scenario)}-{html.escape(c.signal)}'>{html.escape(c.scenario)}: "
                  f"{html.escape(c.signal)}</h3>", f"<p>{html.escape(c.message())}</p>",
                  f"<img alt='{html.escape(c.signal)}: band and run' src='data:image/png;base64,{png}'>"]
    parts += ["<h2>All signals</h2><table><tr><th>scenario</th><th>signal</th><th>result</th>"
              "<th>samples outside (%)</th><th>largest excursion</th><th>at t (s)</th><th>band used (%)</th></tr>"]
    for c in checks:
        at = "" if c.t_worst is None else f"{c.t_worst:.3f}"
        parts.append(f"<tr><td>{html.escape(c.scenario)}</td><td>{html.escape(c.signal)}</td>"
                     f"<td class='{'ok' if c.passed else 'fail'}'>{'ok' if c.passed else 'FAIL'}</td>"
                     f"<td class='num'>{100 * c.fraction:.1f}</td><td class='num'>{c.excess:.4g}</td>"
                     f"<td class='num'>{at}</td><td class='num'>{band_used(c):.0f}</td></tr>")
    parts.append("</table></body></html>\n")
    path = out_dir / "index.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
