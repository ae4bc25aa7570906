"""Runs kept on disk for the checks that need long ones (plasticity, staircase).

Contract: :class:`RunStore` runs a scene on a lattice with one back end and its options, and
writes the run as ``macromol run`` does (``samples.parquet``, ``run.json``, atomically as it
goes) into a folder named after the lattice and a hash of (scene hash, back end, options). A
later call with the same identity reuses the finished run; a run still marked ``running``
(interrupted) or made with other values is run again. ``folder = None`` keeps nothing.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ..backends import get_backend
from ..fileio import json_default
from ..runfiles import RunResult, RunWriter
from ..core import build_model, load_scene

__all__ = ["RunStore"]


class RunStore:
    """Cached runs of one scene with one back end and its options.

    Parameters
    ----------
    folder : path or None
        Where the runs are kept; None: nothing is written or reused (tests that must run).
    max_wall_s : float
        Wall-time cap of one run (its status is then ``wall-limit``, a recorded outcome).
    scene : str
        Bundled scene name or TOML path.
    backend : str
        Registered back end name.
    options : dict, optional
        Back-end options (validated by the back end; unknown ones are errors).
    """

    def __init__(self, folder, max_wall_s: float = 600.0, scene: str = "reversed-torsion",
                 backend: str = "numba-hht", options: dict | None = None):
        self.folder = Path(folder) if folder is not None else None
        self.max_wall_s = max_wall_s
        self.scene = scene
        self.backend = backend
        self.options = dict(options or {})
        self.computed = 0
        self.reused = 0

    def identity(self, scene) -> dict:
        """What a stored run must match to be reused: the scene's hash, the back end and its validated options.

        Parameters
        ----------
        scene : Scene

        Returns
        -------
        dict
        """
        cls = get_backend(self.backend)
        return {"scene_hash": scene.hash(), "backend": cls.name, "options": cls.validate_options(self.options)}

    def run(self, lattice: str, overrides) -> tuple[RunResult, object]:
        """(result, model) of the store's scene with these overrides on this lattice.

        Parameters
        ----------
        lattice : str
        overrides : sequence of str

        Returns
        -------
        (RunResult, Model)
        """
        scene = load_scene(self.scene, overrides=list(overrides), lattice=lattice)
        model = build_model(scene)
        ident = self.identity(scene)
        key = hashlib.sha256(json.dumps(ident, sort_keys=True, default=json_default).encode()).hexdigest()[:12]
        folder = None
        if self.folder is not None:
            folder = self.folder / f"{'x'.join(map(str, scene.lattice))}-{key}"
            result = self._load_matching(folder, ident)
            if result is not None:
                self.reused += 1
                return result, model
        backend = get_backend(self.backend)(model, **self.options)
        sink = RunWriter(folder, backend) if folder is not None else None
        result = backend.run(sink=sink, max_wall_s=self.max_wall_s)
        self.computed += 1
        return result, model

    def _load_matching(self, folder: Path, ident: dict) -> RunResult | None:
        try:
            meta = json.loads((folder / "run.json").read_text())
        except (OSError, json.JSONDecodeError):
            return None
        md = meta.get("metadata") or {}
        if meta.get("status") == "running" or md.get("scene_hash") != ident["scene_hash"] or md.get("backend") != ident["backend"]:
            return None
        # an option asked for as None (the back end's default, e.g. the explicit step) is
        # resolved by the back end and written resolved: it matches whatever was written
        stored = json.loads(json.dumps(md.get("options", {}), default=json_default))
        wanted = json.loads(json.dumps(ident["options"], default=json_default))
        if set(stored) != set(wanted) or any(v is not None and stored[k] != v for k, v in wanted.items()):
            return None
        try:
            return RunResult.load(folder)
        except (OSError, ValueError, KeyError):
            return None
