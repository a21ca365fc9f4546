"""The architecture diagram of docs/api.md ("The layers"): the packages as a stack, each importing
only the ones below it (tests/test_layout.py enforces the order).

Writes docs/figures/layers.svg (plain SVG text, no plotting library):
``python docs/figures/layers.py``; tests/test_docs_reference.py checks the committed file is what
this script writes, so edit LAYERS here, not the SVG."""
from html import escape
from pathlib import Path

#: top to bottom: (group, [(package, what it holds), ...] side by side in one row)
LAYERS = [
    ("harness", [("harness.cli", "the ssmm command: every task a subcommand")]),
    ("harness", [("harness.studies", "validation, regression, calibration, sweeps, benchmarks")]),
    ("harness", [("harness.results", "CSV reader, figures, reports, animations")]),
    ("harness", [("harness.cosim", "system as data, fmpy master, experiment, SSP")]),
    ("harness", [("harness.fmu", "building the FMUs"),
                 ("harness.scenarios", "scenario files, checks")]),
    ("FMUs", [("fmu_src",
               "pythonfmu slaves: plant, drivetrain, arm PID, signals; native loader")]),
    ("core", [("ssmm_core", "the facade: aba, rnea, crba, kinematics, Simulator, load_machine")]),
    ("core", [("ssmm_core.tools", "benchmarks, MuJoCo and Pinocchio peers, symbolic (SymPy)")]),
    ("core", [("ssmm_core.parsers", "machine sources: the machine file (TOML), URDF")]),
    ("core", [("ssmm_core.components",
               "what the FMUs carry: plant, drivetrain, arm PID, signals")]),
    ("core", [("ssmm_core.engine", "spatial algebra, Model/Data, dynamics, contact, integrators")]),
    ("core", [("ssmm_core.kernels", "compiled hot path (numba): buffers in, buffers out")]),
]
#: fill colour of each group's boxes, and the group's label beside its rows
GROUPS = {"harness": ("#e8f0fb", "harness"), "FMUs": ("#fdf0dc", "FMI 2.0 FMUs"),
          "core": ("#e6f4ea", "ssmm_core (no FMI)")}
WIDTH, LEFT, ROW, GAP, TOP = 790, 180, 40, 14, 20  # px


def svg():
    """The diagram as SVG text."""
    height = TOP * 2 + len(LAYERS) * (ROW + GAP) - GAP
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {WIDTH} {height}" '
           f'width="{WIDTH}" height="{height}" font-family="sans-serif" font-size="12">',
           "<title>SSMM layers: each package imports only the ones below it</title>",
           '<defs><marker id="arrow" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="7" '
           'markerHeight="7" orient="auto"><path d="M0,0 L10,5 L0,10 z" fill="#555"/>'
           '</marker></defs>']
    spans = {}
    for i, (group, boxes) in enumerate(LAYERS):
        y = TOP + i * (ROW + GAP)
        spans.setdefault(group, [y, y])[1] = y + ROW
        width = (WIDTH - LEFT - 10 - 10 * (len(boxes) - 1)) / len(boxes)
        for j, (name, what) in enumerate(boxes):
            x = LEFT + j * (width + 10)
            out.append(f'<rect x="{x:.0f}" y="{y}" width="{width:.0f}" height="{ROW}" rx="5" '
                       f'fill="{GROUPS[group][0]}" stroke="#666"/>')
            out.append(f'<text x="{x + 8:.0f}" y="{y + 16}" font-weight="bold" '
                       f'font-family="monospace">{escape(name)}</text>')
            out.append(f'<text x="{x + 8:.0f}" y="{y + 32}" fill="#333">{escape(what)}</text>')
        if i:  # this row imports the one below: the arrow points down, from the row above
            x = LEFT + (WIDTH - LEFT - 10) / 4
            out.append(f'<line x1="{x:.0f}" y1="{y - GAP}" x2="{x:.0f}" y2="{y - 1}" '
                       'stroke="#555" marker-end="url(#arrow)"/>')
    for group, (top, bottom) in spans.items():
        out.append(f'<line x1="{LEFT - 14}" y1="{top}" x2="{LEFT - 14}" y2="{bottom}" '
                   'stroke="#999" stroke-width="3"/>')
        out.append(f'<text x="{LEFT - 22}" y="{(top + bottom) / 2 + 4:.0f}" text-anchor="end" '
                   f'font-weight="bold">{escape(GROUPS[group][1])}</text>')
    out.append(f'<text x="{LEFT}" y="{height - 4}" fill="#555" font-size="11">'
               "arrows: imports (only downwards, tests/test_layout.py)</text>")
    return "\n".join(out + ["</svg>"]) + "\n"


if __name__ == "__main__":
    Path(__file__).with_name("layers.svg").write_text(svg(), encoding="utf-8")
