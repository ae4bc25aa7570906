"""The progress bars of long commands: one set-up, tqdm imported only when a bar is shown."""
from __future__ import annotations

__all__ = ["progress_bar"]


def progress_bar(enabled: bool, **kwargs):
    """A ``tqdm.auto.tqdm`` bar, or None when ``enabled`` is false.

    Parameters
    ----------
    enabled : bool
        Show a bar (a command's ``progress`` / ``--no-progress``).
    **kwargs
        Passed to tqdm (``total``, ``desc``, ``unit``, ``bar_format``, ...).

    Returns
    -------
    tqdm.auto.tqdm or None
        None when disabled: callers test ``bar is not None`` before updating it.
    """
    if not enabled:
        return None
    # imported here so that a command without a bar (--json, a Dask worker) never loads it
    from tqdm.auto import tqdm

    return tqdm(**kwargs)
