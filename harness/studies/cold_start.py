"""First-start benchmark of the FMUs in a C host: ``ssmm bench-start [--fmus DIR] [--fmi 2|3] [--compile]``.

For each FMU, fmusim (the reference C importer; ``$SSMM_FMUSIM``, on PATH, or
``../shared/tools/fmusim/fmusim`` beside a checkout) runs it for one 1 ms step in the environment
a host started from a desktop menu has (``env -i HOME=<new empty folder> PATH=/usr/bin:/bin``):

* **cold**: a new HOME, so the per-user cache is empty: the FMU unpacks its core and loads the
  compiled code ``ssmm build`` shipped in it;
* **warm**: the same HOME again (the core and its compiled code are in the cache).

``--compile`` adds **cold, nothing shipped**: the same FMU with its shipped compiled code taken
out, which compiles every kernel at its first instantiation (minutes: what a first start cost
before the code was shipped). Each line gives the wall time of the whole fmusim process
(instantiate, initialise, one step, terminate) and the FMU's size with and without the shipped code.
By default the FMI 3.0 FMUs (the ``fmi3/`` subfolder, built there if missing) are timed beside
the FMI 2.0 ones, one line each; ``--fmi 2`` or ``--fmi 3`` times one version.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path

from harness.cosim import experiment
from harness.fmu import build

SHIPPED = "resources/ssmm_compiled/"


def find_fmusim() -> str | None:
    """fmusim: $SSMM_FMUSIM, on PATH, or beside a checkout (../shared/tools/fmusim/fmusim)."""
    beside = Path(__file__).resolve().parents[3] / "shared" / "tools" / "fmusim" / "fmusim"
    for candidate in (os.environ.get("SSMM_FMUSIM"), shutil.which("fmusim"), str(beside)):
        if candidate and Path(candidate).is_file():
            return candidate
    return None


def without_shipped_code(fmu: Path, out: Path) -> Path:
    """A copy of ``fmu`` without the compiled code ``ssmm build`` shipped in it."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if not info.filename.startswith(SHIPPED):
                dst.writestr(info, src.read(info))
    return out


def first_step(fmusim: str, fmu: Path, home: Path) -> float:
    """Wall time (s) of fmusim running ``fmu`` for one 1 ms step with a bare environment."""
    started = time.perf_counter()
    run = subprocess.run([fmusim, "--interface-type", "cs", "--stop-time", "0.001", "--output-interval",
                          "0.001", "--output-file", os.devnull, str(fmu)], capture_output=True, text=True,
                         env={"HOME": str(home), "PATH": "/usr/bin:/bin"}, timeout=1800)
    if run.returncode != 0:
        raise RuntimeError(f"fmusim {fmu.name}: exit {run.returncode}: {(run.stdout + run.stderr)[-1500:]}")
    return time.perf_counter() - started


def measure(fmu_dir: Path, fmusim: str, compile_too: bool = False, versions=(2,)):
    """Print, per FMU and FMI version of ``versions``, its cold and warm first start (and without
    shipped code); the FMI 3.0 FMUs are those of ``fmu_dir``'s fmi3/ subfolder."""
    print("FMU first start in fmusim, bare environment (env -i HOME=<new> PATH=/usr/bin:/bin): "
          "instantiate, initialise, one 1 ms step, terminate (whole process, wall time)")
    with tempfile.TemporaryDirectory(prefix="ssmm_start_") as tmp:
        found = [(f, fmi) for fmi in versions for f in build.fmi_dir(fmu_dir, fmi).glob("Ssmm*.fmu")]
        for fmu, fmi in sorted(found, key=lambda pair: (pair[0].stem, pair[1])):  # each FMU's versions together
            home = Path(tempfile.mkdtemp(dir=tmp))
            cold, warm = first_step(fmusim, fmu, home), first_step(fmusim, fmu, home)
            stripped = without_shipped_code(fmu, Path(tmp) / f"{fmi}-{fmu.name}")
            line = (f"  {fmu.stem:15s} FMI {fmi}.0  cold {cold:6.2f} s   warm {warm:5.2f} s   "
                    f"size {fmu.stat().st_size / 1e6:.2f} MB"
                    f" ({stripped.stat().st_size / 1e6:.2f} MB without the shipped compiled code)")
            if compile_too:
                line += f"   cold, nothing shipped: {first_step(fmusim, stripped, Path(tempfile.mkdtemp(dir=tmp))):.1f} s"
            print(line, flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].split(": ", 1)[0])
    p.add_argument("--fmus", default=str(experiment.DEFAULT_FMU_DIR),
                   help="folder of the FMUs, built there if missing (default: %(default)s)")
    p.add_argument("--fmi", type=int, choices=(2, 3), help="time only the FMUs of this FMI version "
                   "(default: both, FMI 3.0's from the fmi3/ subfolder of --fmus)")
    p.add_argument("--compile", action="store_true",
                   help="also time a first start with the shipped compiled code taken out (minutes)")
    args = p.parse_args(argv)
    fmusim = find_fmusim()
    if fmusim is None:
        p.error("fmusim not found: put it on PATH or set SSMM_FMUSIM to its path")
    versions = (args.fmi,) if args.fmi else (2, 3)
    for fmi in versions:
        experiment.ensure_fmus(build.fmi_dir(args.fmus, fmi), fmi=fmi)
    measure(Path(args.fmus), fmusim, args.compile, versions)


if __name__ == "__main__":
    main()
