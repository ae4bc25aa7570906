"""Output folders: checked before any work, named per setting, locked while in use (issue 21).

Contract: :func:`check_writable` turns every reason a folder cannot take results (an empty
path, a file in the way, a read-only place) into one :class:`OutputError` line naming the
path and the reason, before a model is built. :class:`FolderLock` holds an exclusive
``flock`` on ``FOLDER/.macromol.lock`` (holding the owner's PID) for a run's lifetime: a
second process that asks for the same folder gets one line naming the folder and that PID;
the kernel drops the lock with the process, so a killed run leaves no stale lock.
:func:`claim_folder` does both and refuses a folder that holds another result unless the
caller passes ``overwrite``. :func:`run_folder_name` is the default ``macromol run`` folder,
distinct per resolved scene, lattice, back end and options; :func:`run_is_alive` tells a
live run from a dead one by its ``run.json`` (PID, host, heartbeat) and its lock.
"""
from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import socket
import time
from pathlib import Path

from .fileio import json_default

__all__ = ["OutputError", "FolderBusy", "LOCK_FILE", "check_writable", "FolderLock", "claim_folder", "run_identity",
           "run_folder_name", "run_is_alive", "HEARTBEAT_STALE_S"]

#: the lock file inside a locked output folder (ignored when deciding whether a folder is occupied)
LOCK_FILE = ".macromol.lock"

#: a ``running`` run.json whose heartbeat is older than this is taken as dead when its PID
#: cannot be checked (another host): the writer refreshes it at every checkpoint (~2 s) and
#: a control interval of a large lattice can take tens of seconds
HEARTBEAT_STALE_S = 600.0


class OutputError(ValueError):
    """An output folder that cannot be used; the message names the path and the reason."""


class FolderBusy(OutputError):
    """The output folder is locked by another live process (named by its PID)."""


def _shown(path) -> str:
    return str(path)


def check_writable(path, what: str = "--out") -> Path:
    """Check that ``path`` can be (or is) a folder this process can write results into.

    The folder and its parents are created; a probe file is written and removed, since
    permission bits do not tell (root ignores them, a read-only mount does not show in them).

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        The option named in the messages.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputError
        Empty path, a file at the path or at one of its parents, or a place where this
        process cannot create a folder or a file.
    """
    if path is None or not str(path).strip():
        raise OutputError(f"{what} = {str(path)!r} is not allowed: an empty path; give a folder, or omit {what} "
                          f"for the default")
    p = Path(path)
    for parent in (p, *p.parents):
        if parent.exists() and not parent.is_dir():
            where = "is a file" if parent == p else f"lies under the file '{_shown(parent)}'"
            raise OutputError(f"{what} = '{_shown(p)}' is not allowed: it {where}; allowed: a folder path")
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / f".macromol-write-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        reason = exc.strerror or str(exc)
        if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
            reason = f"not writable ({exc.strerror})"
        raise OutputError(f"{what} = '{_shown(p)}' is not allowed: {reason}; allowed: a folder this user can write") from None
    return p


class FolderLock:
    """An exclusive, process-lifetime lock on an output folder (``fcntl.flock``).

    Re-entrant within one process (the CLI claims the folder before building the model, the
    run writer then takes the same lock). The lock file is removed at release; a lock taken
    on a file that was removed meanwhile is retaken on the new one.

    Parameters
    ----------
    folder : path
    """

    _held: dict[str, list] = {}  # realpath -> [fd, count]

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_FILE
        self._key = None

    def acquire(self) -> "FolderLock":
        """Take the lock or raise :class:`FolderBusy` naming the folder and the holder's PID."""
        if self._key is not None:
            return self
        self.folder.mkdir(parents=True, exist_ok=True)
        key = os.path.realpath(self.path)
        held = FolderLock._held.get(key)
        if held is not None:
            held[1] += 1
            self._key = key
            return self
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    os.close(fd)
                    raise
                try:
                    pid = os.read(fd, 64).decode(errors="replace").split()[0]
                except (OSError, IndexError):
                    pid = "unknown"
                os.close(fd)
                raise FolderBusy(f"output folder '{_shown(self.folder)}' is in use by another run (PID {pid}); wait for "
                                 f"it to end, stop it, or choose another --out") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the holder removed the file between our open and our lock: retake
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()} {socket.gethostname()}\n".encode())
        FolderLock._held[key] = [fd, 1]
        self._key = key
        return self

    def release(self) -> None:
        """Drop the lock (the last holder in this process removes the lock file)."""
        key, self._key = self._key, None
        if key is None:
            return
        held = FolderLock._held.get(key)
        if held is None:
            return
        held[1] -= 1
        if held[1] > 0:
            return
        del FolderLock._held[key]
        try:
            os.unlink(key)  # while still locked: no other process holds it
        except OSError:
            pass
        os.close(held[0])

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()

    def __del__(self):  # pragma: no cover - a writer dropped without its final call
        try:
            self.release()
        except Exception:
            pass


def claim_folder(path, overwrite: bool = False, results=(), what: str = "--out", hint: str = "",
                 resumable=()) -> FolderLock:
    """Check, lock and (when allowed) clear an output folder before any work starts.

    Parameters
    ----------
    path : path
    overwrite : bool
        Replace a result already in the folder (its ``results`` files are removed).
    results : sequence of str
        The file names that make up a result of this command: a folder holding any other
        entry is refused even with ``overwrite`` (it is not ours to clear).
    what : str
        The option named in the messages.
    hint : str
        Extra advice appended to the "occupied" message.
    resumable : sequence of str
        Entries a new command continues from (the report's ``cache``): they neither make
        the folder occupied nor are removed by ``overwrite``.

    Returns
    -------
    FolderLock
        Held; release it (or let the run writer do so) when the command ends.

    Raises
    ------
    OutputError
        Unusable path, occupied folder without ``overwrite``, or a folder locked by a live run.
    """
    folder = check_writable(path, what)
    lock = FolderLock(folder).acquire()
    try:
        entries = sorted(e.name for e in folder.iterdir() if e.name != LOCK_FILE and e.name not in resumable)
        if entries:
            foreign = [e for e in entries if e not in results and not e.startswith(".")]
            if not overwrite:
                raise OutputError(f"output folder '{_shown(folder)}' is not empty (holds {', '.join(entries[:4])}"
                                  f"{', …' if len(entries) > 4 else ''}); pass --overwrite to replace it{hint}, "
                                  f"or choose another {what}")
            if foreign:
                raise OutputError(f"output folder '{_shown(folder)}' holds files that are not a result of this command "
                                  f"({', '.join(foreign[:4])}); --overwrite clears only {', '.join(results)}; "
                                  f"choose another {what}")
            for name in results:
                target = folder / name
                if target.is_dir() and not target.is_symlink():
                    import shutil

                    shutil.rmtree(target)
                elif target.exists() or target.is_symlink():
                    target.unlink()
    except BaseException:
        lock.release()
        raise
    return lock


def run_identity(scene, backend_cls, options: dict) -> dict:
    """What makes two runs the same run: the resolved scene (its hash covers every ``--set``,
    the lattice and the time scale), the back end and its validated options (``--tol``,
    ``--dt``, ``--option``)."""
    return {"scene_hash": scene.hash(), "backend": backend_cls.name, "options": backend_cls.validate_options(dict(options))}


def _canon(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=json_default)


def identity_key(identity: dict) -> str:
    """12 hex digits of the sha256 of the canonical JSON of a run identity."""
    return hashlib.sha256(_canon(identity).encode()).hexdigest()[:12]


def run_folder_name(scene, backend_cls, options: dict) -> str:
    """``SCENE-LATTICE-BACKEND-KEY``: the default ``macromol run`` folder name, KEY a short
    hash of :func:`run_identity` (runs with other settings land in other folders)."""
    shape = "x".join(map(str, scene.lattice))
    return f"{scene.name}-{shape}-{backend_cls.name}-{identity_key(run_identity(scene, backend_cls, options))}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _locked(folder: Path) -> bool | None:
    """True when the folder's lock file is held by a process, False when not, None without one."""
    path = folder / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def run_is_alive(folder, now: float | None = None) -> bool:
    """Whether the run writing ``folder`` is still running.

    A ``run.json`` with a final status is not alive. A ``running`` one is alive while its
    writer holds the folder's lock, or (without a lock file) while its PID exists on this
    host; from another host, while its heartbeat is younger than :data:`HEARTBEAT_STALE_S`.
    A process killed with SIGKILL leaves ``running`` behind: this says it is dead.

    Parameters
    ----------
    folder : path
    now : float, optional
        Unix time to judge the heartbeat against (default: now).

    Returns
    -------
    bool
    """
    folder = Path(folder)
    try:
        meta = json.loads((folder / "run.json").read_text())
    except (OSError, ValueError):
        return False
    if meta.get("status") != "running":
        return False
    if meta.get("host") not in (None, socket.gethostname()):
        beat = meta.get("heartbeat_unix")
        return beat is not None and (now if now is not None else time.time()) - float(beat) < HEARTBEAT_STALE_S
    locked = _locked(folder)
    if locked is not None:
        return locked
    pid = meta.get("pid")
    return pid is not None and _pid_alive(int(pid))
