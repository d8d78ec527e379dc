"""Output folders: written whole or not at all, and never at the cost of a file the tool did not write.

Rules (docs/outputs.md "What a command replaces"):

- **A manifest.** Every output folder holds ``.rvio2-written``: the paths (relative, one per line) of the
  files rvio2 wrote there. A later run into the same folder replaces exactly those files (or deletes
  them when it no longer writes them) and nothing else: a user's ``notes.txt`` beside them, or a
  ``my.png`` inside a folder rvio2 wrote, stays.
- **Foreign files are never overwritten without ``--force``.** A folder that is not empty and holds no
  manifest is refused before any work (its files are not rvio2's to replace); a file of the same name as
  one rvio2 is about to write, that the manifest does not list, is refused too. ``--force`` lets rvio2
  write into such a folder, replacing only files of the names it writes; it never deletes a folder.
- **Checked before any work** (:func:`check_output_dir`): ``--out`` is not a file, its parent is a
  folder, and the folder (or the first existing ancestor) is writable.
- **Nothing partial.** Everything is written into ``.NAME.partial-PID-XXXX`` beside the folder and moved
  into place at the end, with Ctrl-C and SIGTERM held back during the move; on any exception
  (bad input, Ctrl-C, SIGTERM) the temporary folder is deleted. A temporary folder of a process that
  no longer exists (killed with SIGKILL) is deleted by the next run into the same folder.
"""
from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import tempfile
import threading
from pathlib import Path

from .errors import DataError

MANIFEST = ".rvio2-written"
_PARTIAL = re.compile(r"^\.(?P<name>.+)\.partial-(?P<pid>\d+)-")
_forced: set[Path] = set()  # folders a command was allowed (--force) to write beside foreign files
_commits: dict[Path, dict] = {}  # folder -> what its last move into place did (replaced_words)


def _manifest(out_dir: Path) -> set[str] | None:
    """The paths the manifest lists, or None when the folder holds none."""
    path = out_dir / MANIFEST
    if not path.is_file():
        return None
    return {line.strip() for line in path.read_text(errors="replace").splitlines()
            if line.strip() and not line.startswith("#")}


def _foreign_entries(out_dir: Path) -> list[str]:
    """Top-level entries of ``out_dir`` that are not rvio2's (no manifest, or not under a listed path)."""
    listed = _manifest(out_dir)
    tops = None if listed is None else {p.split("/", 1)[0] for p in listed}
    names = sorted(e.name for e in out_dir.iterdir() if e.name != MANIFEST and not _PARTIAL.match(e.name))
    return names if tops is None else [n for n in names if n not in tops]


def check_output_dir(out_dir: str | Path, force: bool = False, option: str = "--out") -> Path:
    """Refuse an output folder before any work: DataError (``OUT: problem``) when ``out_dir`` is a file,
    sits below a file, cannot be written, or holds files rvio2 did not write and ``force`` is not given.
    With ``force`` the folder is remembered: :func:`atomic_output_dir` may then replace foreign files
    of the names it writes. Returns the folder."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise DataError(out_dir, f"{option} names a file, not a folder: give a folder name")
    ancestor = out_dir.absolute().parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise DataError(ancestor, f"is a file, so {option} {out_dir} cannot be created below it")
    writable = out_dir if out_dir.is_dir() else ancestor
    parent = out_dir.absolute().parent
    for folder in {writable, parent if parent.is_dir() else ancestor}:
        if not os.access(folder, os.W_OK | os.X_OK):
            raise DataError(folder, f"not writable: {option} {out_dir} cannot be written")
    if out_dir.is_dir() and not force:
        foreign = _foreign_entries(out_dir)
        if foreign and _manifest(out_dir) is None:
            shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
            raise DataError(out_dir, f"{option} holds files rvio2 did not write ({shown}): choose a new or empty "
                                     "folder, or add --force to write beside them (rvio2 then replaces only files "
                                     "of the names it writes)")
    if force:
        _forced.add(out_dir.absolute())
    return out_dir


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale_partials(out_dir: Path) -> None:
    """Delete ``.NAME.partial-PID-*`` folders beside ``out_dir`` whose process no longer runs."""
    parent = out_dir.absolute().parent
    if not parent.is_dir():
        return
    for entry in parent.iterdir():
        m = _PARTIAL.match(entry.name)
        if m and m.group("name") == out_dir.name and int(m.group("pid")) != os.getpid() and not _alive(int(m.group("pid"))):
            shutil.rmtree(entry, ignore_errors=True)


def _files(root: Path) -> list[str]:
    """Every file (and symlink) below ``root``, as POSIX paths relative to it, sorted."""
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        rel = Path(dirpath).relative_to(root)
        out += [(rel / f).as_posix() for f in filenames]
        out += [(rel / d).as_posix() for d in dirnames if (Path(dirpath) / d).is_symlink()]
    return sorted(out)


@contextlib.contextmanager
def _signals_held():
    """Hold Ctrl-C and SIGTERM back for the block (the move into place), then deliver them. Only the main
    thread can install handlers; elsewhere the block runs as is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:
        signal.signal(s, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for s in dict.fromkeys(received):
            signal.raise_signal(s)


def _commit(tmp: Path, out_dir: Path, force: bool) -> list[str]:
    """Move the files of ``tmp`` into ``out_dir`` (rules in the module docstring); return their paths."""
    listed = _manifest(out_dir) or set()
    new = [p for p in _files(tmp) if p != MANIFEST]
    existing = {p for p in _files(out_dir) if p != MANIFEST and not _PARTIAL.match(p.split("/", 1)[0])} \
        if out_dir.is_dir() else set()
    for rel in new:  # every refusal before the first move
        target = out_dir / rel
        blocking = next((a for a in [*reversed(Path(rel).parents[:-1]), Path(rel)]
                         if (out_dir / a).exists() or (out_dir / a).is_symlink()), None)
        if blocking is None:
            continue
        b = out_dir / blocking
        if blocking != Path(rel):  # an ancestor of a file to write
            if b.is_dir() and not b.is_symlink():
                continue
            raise DataError(b, f"is a file where rvio2 writes the folder {blocking}: not replaced")
        if target.is_dir() and not target.is_symlink():
            raise DataError(target, "is a folder where rvio2 writes a file: not replaced")
        if rel not in listed and not force:
            raise DataError(target, "exists and was not written by rvio2: not replaced (move it away, or add "
                                    "--force to replace it)")
    with _signals_held():
        for rel in new:
            target = out_dir / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp / rel, target)
        for rel in sorted(listed - set(new)):  # rvio2's files of an earlier run that this run does not write
            stale = out_dir / rel
            if stale.is_file() or stale.is_symlink():
                stale.unlink()
            for folder in Path(rel).parents[:-1]:  # and the folders that leaves empty
                with contextlib.suppress(OSError):
                    (out_dir / folder).rmdir()
        manifest = out_dir / f".{MANIFEST}.new"
        manifest.write_text("# files written by rvio2 (replaced or deleted by its next run here; docs/outputs.md)\n"
                            + "".join(f"{p}\n" for p in new))
        os.replace(manifest, out_dir / MANIFEST)
    _commits[out_dir.absolute()] = {"replaced": len(existing & set(new)), "deleted": len(listed - set(new)),
                                    "kept": len(existing - listed - set(new))}
    return new


def replaced_words(out_dir: str | Path) -> str | None:
    """What the last write into ``out_dir`` replaced, in words, when it replaced or deleted an earlier run's
    files (None otherwise): ``OUT: replaced 7 files of an earlier rvio2 run; kept 2 files it did not write``."""
    c = _commits.get(Path(out_dir).absolute())
    if not c or not (c["replaced"] or c["deleted"]):
        return None
    parts = [f"replaced {c['replaced']} files of an earlier rvio2 run"]
    if c["deleted"]:
        parts.append(f"deleted {c['deleted']} of its files this run does not write")
    if c["kept"]:
        parts.append(f"kept {c['kept']} files rvio2 did not write")
    return f"{out_dir}: " + "; ".join(parts)


@contextlib.contextmanager
def atomic_output_dir(out_dir: str | Path, force: bool = False):
    """Yield a fresh temporary folder next to ``out_dir``; on success its files are moved into ``out_dir``
    (created if needed) by the rules of the module docstring; on any exception it is deleted and
    ``out_dir`` is untouched. ``force``: as ``--force`` (also implied by :func:`check_output_dir`'s)."""
    out_dir = Path(out_dir)
    force = force or out_dir.absolute() in _forced
    check_output_dir(out_dir, force=force)
    _remove_stale_partials(out_dir)
    parent = out_dir.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    try:
        with _signals_held():  # a signal between the folder's creation and this try would leave it behind
            tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-{os.getpid()}-", dir=parent))
        yield tmp
        out_dir.mkdir(parents=True, exist_ok=True)
        _commit(tmp, out_dir, force)
    finally:
        if tmp is not None:
            with _signals_held():  # and one during the clean-up would stop it half-way
                shutil.rmtree(tmp, ignore_errors=True)
