"""A run's results folder: one run at a time, and never another run's files beside its own.

:func:`claim` is what every command that writes a run folder (``ssmm run``, ``rerun``,
``validate``, and :func:`harness.cosim.experiment.run_scenario` for any caller) goes through:

- **the lock**: ``.ssmm-lock`` in the folder, held with ``fcntl.flock`` for as long as the run
  lasts and holding the run's pid, host, start time and command. A second run into the folder
  while the first runs is refused (:class:`FolderBusy`, exit 2) naming the first. The kernel
  drops the lock of a process that dies (even by SIGKILL), so a lock file left behind is taken
  over, with a note saying whose it was;
- **an earlier run**: a folder holding an earlier run's files (:data:`RUN_FILES`) is refused
  (:class:`EarlierRun`, exit 2) unless ``force``; with ``force`` every one of those files is
  removed before the run starts (results, run.json, figures, report, animation), so the folder
  holds this run's files only. Files that no run writes are left alone.

``ssmm sweep`` takes the lock alone (:func:`locked`): it resumes its own folder on purpose.
:func:`default_folder` names a run's folder when none is given.
"""
from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import os
import socket
import sys
import threading
from pathlib import Path

from harness.scenarios import ScenarioError

LOCK_NAME = ".ssmm-lock"
#: what a run (and what is drawn from it afterwards) writes into its folder: an earlier run's
#: files, which a new run refuses to sit beside (glob patterns in the folder itself)
RUN_FILES = ("results.csv", "run.json", "scenario.toml", "report.html", "terrain.toml", "*.png",
             "animation.*", "contact_points*.npz", "run.json.*.tmp")


def default_folder(root, scenario_name: str, machine=None) -> Path:
    """The results folder of a run of ``scenario_name`` on ``machine`` when none is given:
    ``root/<scenario>`` for the default machine (the Cat 262C), ``root/<scenario>-<machine>``
    for another (its shipped name or its file's stem), so that two machines never share one."""
    from ssmm_core.parsers import machine as machines

    m = machines.load(machine)
    default = m.path == machines.resolve(None)
    return Path(root) / (scenario_name if default else f"{scenario_name}-{m.key}")


class FolderBusy(ScenarioError):
    """Another run holds the folder's lock (exit 2: refused before anything ran)."""


class EarlierRun(ScenarioError):
    """The folder holds an earlier run's results and ``force`` was not given (exit 2)."""


def earlier_files(folder, depth: int = 0) -> list[Path]:
    """The files of an earlier run in ``folder`` (:data:`RUN_FILES`; in its subfolders down to
    ``depth`` levels too), sorted; [] for none."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    levels = ["/".join(["*"] * n) for n in range(depth + 1)]
    return sorted({p for level in levels for pattern in RUN_FILES
                   for p in folder.glob(f"{level}/{pattern}" if level else pattern) if p.is_file()})


def describe_earlier(folder) -> str:
    """What the earlier run of ``folder`` was, from its run.json: "straight, complete, started at ..."."""
    try:
        meta = json.loads((Path(folder) / "run.json").read_text(encoding="utf-8"))
        parts = [str(meta.get("scenario")), str(meta.get("status"))]
        if meta.get("started"):
            parts.append(f"started {meta['started']}")
        return ", ".join(parts)
    except (OSError, ValueError, AttributeError):
        return "its run.json unreadable or missing"


def check_earlier(folder, force: bool, option: str = "--force", depth: int = 0):
    """Refuse (:class:`EarlierRun`) a folder holding an earlier run's files (:func:`earlier_files`)
    unless ``force``; with ``force`` remove them. ``option``: the flag named in the refusal."""
    files = earlier_files(folder, depth)
    if not files:
        return
    if not force:
        what = describe_earlier(folder) if (Path(folder) / "run.json").is_file() else \
            f"{files[0].relative_to(folder)} ..."
        raise EarlierRun(f"{folder} holds an earlier run ({what}): give {option} to replace it, or --out "
                         "another folder")
    for path in files:
        path.unlink(missing_ok=True)


def _holder_text(info: dict) -> str:
    return (f"pid {info.get('pid')} on {info.get('host')}, started {info.get('started')}"
            + (f": {info['command']}" if info.get("command") else ""))


def _read_holder(fd) -> dict:
    os.lseek(fd, 0, os.SEEK_SET)
    try:
        return json.loads(os.read(fd, 65536).decode("utf-8") or "{}")
    except ValueError:
        return {}


def now_text() -> str:
    """The time now, UTC, to the second (ISO 8601): run.json's ``started`` and the lock's."""
    return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()


def _acquire(folder: Path, command: str) -> int:
    """The descriptor of ``folder/.ssmm-lock``, locked (flock) and holding this run's pid, host,
    start time and command; FolderBusy if another process holds it."""
    path = folder / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise FolderBusy(f"{folder} is in use by another run ({_holder_text(holder)}): wait for it to end, "
                             "or give another --out") from None
        try:  # a holder that ended unlinked the file after we opened it: lock the new one instead
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    earlier = _read_holder(fd)
    if earlier.get("pid"):  # its process died without unlocking (SIGKILL, a crash)
        print(f"note: {folder}: taking over the lock of a run that no longer runs ({_holder_text(earlier)})",
              file=sys.stderr)
    info = {"pid": os.getpid(), "host": socket.gethostname(), "started": now_text(), "command": command}
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, json.dumps(info).encode("utf-8"))
    return fd


def _release(folder: Path, fd: int):
    """Remove the lock file (while still holding it: a waiting run then locks a new file) and unlock."""
    try:
        (folder / LOCK_NAME).unlink(missing_ok=True)
    finally:
        os.close(fd)


#: the folders this process holds: resolved path -> the holding thread (a command that claims its
#: folder before building the FMUs, then runs into it, holds it once)
_HELD: dict = {}


@contextlib.contextmanager
def locked(folder, command: str | None = None):
    """Hold ``folder``'s lock (the folder made if missing) inside the block; FolderBusy if another
    run holds it. ``command``: what the lock records (default: this process's command line).
    Locking a folder this thread holds already does nothing more. Alone (without :func:`claim`)
    for a folder that a second command reuses on purpose: a sweep resumes its own."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    key = str(folder.resolve())
    if _HELD.get(key) == threading.get_ident():
        yield folder
        return
    if key in _HELD:
        raise FolderBusy(f"{folder} is in use by another run of this process")
    fd = _acquire(folder, command if command is not None else " ".join(["ssmm", *sys.argv[1:]]))
    _HELD[key] = threading.get_ident()
    try:
        yield folder
    finally:
        del _HELD[key]
        _release(folder, fd)


@contextlib.contextmanager
def claim(folder, force: bool = False, command: str | None = None, option: str = "--force", depth: int = 0):
    """Hold ``folder`` (made if missing) for one run: its lock (:func:`locked`), then the earlier
    run's files refused or, with ``force``, removed (:func:`check_earlier`; ``depth``: in
    subfolders that deep too, for a folder of runs). Claiming a folder this thread holds
    already does nothing more."""
    key = str(Path(folder).resolve())
    nested = _HELD.get(key) == threading.get_ident()
    with locked(folder, command) as held:
        if not nested:
            check_earlier(held, force, option, depth)
        yield held
