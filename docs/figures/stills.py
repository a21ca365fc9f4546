"""The run figures of docs/first-hour.md and docs/machines.md, made by the commands those pages
describe (minutes: they build the FMUs and simulate, so they are committed, not made when the
docs build):

- ``straight_position_velocity.png``: ``ssmm run straight``'s fig. 4.2 (position and speed);
- ``straight_animation.png``: ``ssmm animate RUN_DIR``'s poster frame of that run;
- ``stability_cat262c.png``: ``ssmm stability``'s polar diagram of the Cat 262C.

Run ``python docs/figures/stills.py [--fmus DIR]``; each image is re-encoded with a 64-colour
palette (PIL, which matplotlib brings) to stay well under 100 kB."""
import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
COLOURS = 64  # palette size of the committed PNGs: the figures are flat colours and lines
#: committed name -> (folder key, file the command writes there)
STILLS = {"straight_position_velocity.png": ("run", "fig4_2_position_velocity.png"),
          "straight_animation.png": ("run", "animation_poster.png"),
          "stability_cat262c.png": ("stability", "stability.png")}


def ssmm(*args):
    """Run one ``ssmm`` subcommand with this interpreter; stop on its failure."""
    subprocess.run([sys.executable, "-m", "harness.cli", *map(str, args)], check=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmus", help="folder of built FMUs (ssmm run --fmus)")
    args = parser.parse_args(argv)
    from PIL import Image
    with tempfile.TemporaryDirectory(prefix="ssmm-stills-") as tmp:
        folders = {"run": Path(tmp) / "straight", "stability": Path(tmp) / "stability"}
        fmus = ["--fmus", args.fmus] if args.fmus else []
        ssmm("run", "straight", "--out", folders["run"], *fmus)
        ssmm("animate", folders["run"])
        ssmm("stability", "--out", folders["stability"])
        for name, (key, made) in STILLS.items():
            image = Image.open(folders[key] / made).convert("RGB")
            palette = image.quantize(colors=COLOURS, method=Image.Quantize.MEDIANCUT)
            palette.save(HERE / name, optimize=True)
            print(f"wrote {HERE / name} ({(HERE / name).stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
