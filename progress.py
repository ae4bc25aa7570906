"""The progress bars of long commands: one set-up, tqdm imported only when a bar is shown."""
from __future__ import annotations

__all__ = ["progress_bar", "NullBar"]


class NullBar:
    """A bar that draws nothing: what :func:`progress_bar` returns disabled with ``null=True``,
    for loops that call the bar's methods unconditionally."""

    n = 0

    def update(self, n=1):
        """Do nothing (tqdm's ``update``)."""

    def set_description(self, desc=None, refresh=True):
        """Do nothing (tqdm's ``set_description``)."""

    def set_postfix_str(self, s="", refresh=True):
        """Do nothing (tqdm's ``set_postfix_str``)."""

    def refresh(self):
        """Do nothing (tqdm's ``refresh``)."""

    def close(self):
        """Do nothing (tqdm's ``close``)."""


def progress_bar(enabled: bool, null: bool = False, **kwargs):
    """A ``tqdm.auto.tqdm`` bar, or None (``null``: a :class:`NullBar`) when ``enabled`` is false.

    Parameters
    ----------
    enabled : bool
        Show a bar (a command's ``progress`` / ``--no-progress``).
    null : bool
        Disabled, return a :class:`NullBar` instead of None.
    **kwargs
        Passed to tqdm (``total``, ``desc``, ``unit``, ``bar_format``, ``disable=None`` to
        stay silent off a terminal, ...).

    Returns
    -------
    tqdm.auto.tqdm, NullBar or None
        None when disabled (without ``null``): callers test ``bar is not None`` before updating it.
    """
    if not enabled:
        return NullBar() if null else None
    # imported here so that a command without a bar (--json, a Dask worker) never loads it
    from tqdm.auto import tqdm

    return tqdm(**kwargs)
