"""Files written safely and values written as JSON: the helpers every writer of macromol shares.

Contract: :func:`atomic_write` replaces a file through a temporary file in its folder and
``os.replace`` (a reader sees the old file or the new one, never half of one), with the
permissions a plain ``open()`` would have given it; :func:`json_default` is the one
``default=`` of ``json.dumps`` for numpy scalars and arrays; :func:`versions` the versions a
result depends on. It imports nothing of macromol, so any module may use it.
"""
from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["atomic_write", "json_default", "versions", "iso_time"]


def versions() -> dict:
    """Versions of Python and the packages a result depends on.

    Returns
    -------
    dict
        ``{"python": ..., "macromol": ..., "numpy": ..., ...}``; None for a package that is
        not installed.
    """
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("macromol", "numpy", "scipy", "numba", "pandas", "heyoka"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


def _umask() -> int:
    """The process umask, read without changing it where the kernel says it (Linux ≥ 4.7):
    ``os.umask`` can only be read by setting it, which races with other threads' files."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path, write) -> None:
    """Replace ``path`` atomically with what ``write(tmp_path)`` writes.

    Parameters
    ----------
    path : path-like
        The file to (re)place; its folder is created when missing.
    write : callable
        ``write(tmp)`` writes the whole content to the temporary path ``tmp`` (a str in the
        same folder, so that ``os.replace`` is a rename).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        # mkstemp makes the file 0600 whatever the umask; the result gets the permissions
        # a plain open() would have given it (issue 21: results were -rw------- for everyone)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def json_default(o):
    """``default=`` for :func:`json.dumps`: numpy integers, floats and arrays as Python
    values, tuples and sets as lists, anything else as its ``str``.

    Parameters
    ----------
    o : object
        A value :mod:`json` cannot write itself.
    """
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (tuple, set)):
        return list(o)
    return str(o)


def iso_time(t: float) -> str:
    """Local ISO 8601 time of the Unix time ``t``, to the millisecond, with its UTC offset.

    Parameters
    ----------
    t : float
        Seconds since the epoch.
    """
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(t)) + f".{int(1000 * (t % 1)):03d}" + time.strftime("%z", time.localtime(t))
