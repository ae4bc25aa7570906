"""The columns of a run's samples (``samples.parquet`` and ``RunResult.samples``), named once.

Every name carries its unit (SI, angles in radians), as the JSON summary's keys do
(``peak_torque_Nm``, ``residual_twist_deg``). Readers use :data:`COL` (``s[COL.twist]``), not
string literals, so a misspelt column is an ``AttributeError`` at the line that misspells it.
Energies (kinetic, stored, work, dissipation, ledger residual) are changes since the run's
first sample: the lattice at rest for a run from the start, the restart state for a restart
(the pair energy itself is a binding energy, about −2.4e4 J on the default scene, which
says nothing to a reader).

Files written before the unit suffixes (``t``, ``twist``, ``U_pair`` absolute, …) are read by
:func:`read_samples`, which renames their columns and takes the first sample's energies off.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

__all__ = ["COL", "SAMPLE_COLUMNS", "WORK_COLUMNS", "STORED_COLUMNS", "UNITS", "LEGACY_NAMES",
           "read_samples", "from_legacy"]


@dataclass(frozen=True)
class _Columns:
    t: str = "t_s"
    theta_R: str = "theta_R_rad"
    theta_L: str = "theta_L_rad"
    twist: str = "twist_rad"
    torque: str = "torque_Nm"
    drive_torque: str = "drive_torque_Nm"
    contact_torque_left: str = "contact_torque_left_Nm"
    contact_torque_right: str = "contact_torque_right_Nm"
    mode: str = "mode"
    KE: str = "KE_J"
    U_pair: str = "U_pair_J"
    U_contact: str = "U_contact_J"
    U_spring: str = "U_spring_J"
    U_gravity: str = "U_gravity_J"
    W_driven: str = "W_driven_J"
    D_pair: str = "D_pair_J"
    D_contact: str = "D_contact_J"
    D_friction: str = "D_friction_J"
    D_grip: str = "D_grip_J"
    residual: str = "residual_J"
    corner_ax: str = "corner_ax_m_s2"
    corner_ay: str = "corner_ay_m_s2"
    corner_az: str = "corner_az_m_s2"
    #: derived by :func:`macromol.core.curves.without_backlash`, not stored in the file
    twist_nb: str = "twist_nb_rad"


#: the column names: ``COL.twist == "twist_rad"``
COL = _Columns()
#: the work integrals, in the order of the kernels' rate entries (``layout.RATE_INDEX``)
WORK_COLUMNS = (COL.W_driven, COL.D_pair, COL.D_contact, COL.D_friction, COL.D_grip)
#: the stored energies (kinetic and potential) of the ledger
STORED_COLUMNS = (COL.KE, COL.U_pair, COL.U_contact, COL.U_spring, COL.U_gravity)
#: the file's columns, in order
SAMPLE_COLUMNS = (
    COL.t, COL.theta_R, COL.theta_L, COL.twist, COL.torque, COL.drive_torque, COL.contact_torque_left,
    COL.contact_torque_right, COL.mode, *STORED_COLUMNS, *WORK_COLUMNS, COL.residual,
    COL.corner_ax, COL.corner_ay, COL.corner_az,
)

#: unit and meaning of every column, written into the Parquet schema metadata
#: (``pyarrow.parquet.read_schema(path).field(name).metadata``) and tabled in docs/outputs.md
UNITS = {
    COL.t: ("s", "simulated time"),
    COL.theta_R: ("rad", "driven (right) grip angle"),
    COL.theta_L: ("rad", "left grip angle (its rotor; 0 for a clamped scene)"),
    COL.twist: ("rad", "twist of the bar, theta_R - theta_L"),
    COL.torque: ("N m", "curve torque: the torque in the left grip's elastic-damping element, k θ_L + c θ̇_L (paper Fig. 11; clamped scenes: the left layer's reaction)"),
    COL.drive_torque: ("N m", "torque the drive applies"),
    COL.contact_torque_left: ("N m", "contact torque of the left socket on the bar"),
    COL.contact_torque_right: ("N m", "contact torque of the right socket on the bar"),
    COL.mode: ("1", "load-schedule mode 1-9"),
    COL.KE: ("J", "kinetic energy, change since the first sample"),
    COL.U_pair: ("J", "pair potential energy, change since the first sample (the rest lattice)"),
    COL.U_contact: ("J", "contact energy, change since the first sample"),
    COL.U_spring: ("J", "grip spring energy, change since the first sample"),
    COL.U_gravity: ("J", "gravity energy, change since the first sample"),
    COL.W_driven: ("J", "work done by the drive since the first sample"),
    COL.D_pair: ("J", "energy dissipated in the pairs: damping, and the slider law's slip"),
    COL.D_contact: ("J", "energy dissipated by contact damping"),
    COL.D_friction: ("J", "energy dissipated by contact friction"),
    COL.D_grip: ("J", "energy dissipated by the grip damper"),
    COL.residual: ("J", "energy-ledger residual: W_driven - stored - dissipated"),
    COL.corner_ax: ("m/s^2", "acceleration of the corner particle, x"),
    COL.corner_ay: ("m/s^2", "acceleration of the corner particle, y"),
    COL.corner_az: ("m/s^2", "acceleration of the corner particle, z"),
}

#: the names files had before the unit suffixes (issue 21)
LEGACY_NAMES = {
    "t": COL.t, "theta_R": COL.theta_R, "theta_L": COL.theta_L, "twist": COL.twist, "torque": COL.torque,
    "drive_torque": COL.drive_torque, "contact_torque_left": COL.contact_torque_left,
    "contact_torque_right": COL.contact_torque_right, "KE": COL.KE, "U_pair": COL.U_pair, "U_contact": COL.U_contact,
    "U_spring": COL.U_spring, "U_gravity": COL.U_gravity, "W_driven": COL.W_driven, "D_pair": COL.D_pair,
    "D_contact": COL.D_contact, "D_friction": COL.D_friction, "D_grip": COL.D_grip, "residual": COL.residual,
    "corner_ax": COL.corner_ax, "corner_ay": COL.corner_ay, "corner_az": COL.corner_az,
}

assert set(f.name for f in fields(_Columns)) - {"twist_nb"} == {k for k in LEGACY_NAMES} | {"mode"}


def from_legacy(df):
    """Samples with today's names from a frame with the old ones (unchanged if already new).

    Old files stored the absolute stored energies; their first sample is taken off, so a
    migrated frame reads like a new one.
    """
    if COL.t in df.columns or "t" not in df.columns:
        return df
    df = df.rename(columns=LEGACY_NAMES)
    for name in STORED_COLUMNS:
        if name in df.columns and len(df):
            df[name] = df[name] - df[name].iloc[0]
    return df


def read_samples(path, columns=None):
    """A ``samples.parquet`` (or any samples file) as a DataFrame with :data:`COL` names.

    Parameters
    ----------
    path : path-like
    columns : sequence of str, optional
        Only these columns (today's names; read from an old file under its old names).
    """
    import pandas as pd
    import pyarrow.parquet as pq

    names = pq.read_schema(path).names
    legacy = COL.t not in names and "t" in names
    if columns is None:
        want = None
    elif legacy:
        back = {v: k for k, v in LEGACY_NAMES.items()}
        # the first sample's energies are needed to offset them: read whole columns, not filters
        want = [back.get(c, c) for c in columns]
    else:
        want = list(columns)
    df = pd.read_parquet(path, columns=want)
    return from_legacy(df) if legacy else df


def parquet_metadata() -> dict:
    """Schema metadata (bytes → bytes) stating the units of every column, for ``to_parquet``."""
    import json

    return {b"macromol.units": json.dumps({k: v[0] for k, v in UNITS.items()}).encode(),
            b"macromol.columns": json.dumps({k: v[1] for k, v in UNITS.items()}).encode(),
            b"macromol.energies": b"changes since the first sample (the rest lattice, or the restart state)"}


def write_samples(df, path) -> None:
    """Write samples as Parquet with the units in the schema (per field and for the file)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    schema_fields = []
    for field in table.schema:
        unit = UNITS.get(field.name)
        schema_fields.append(field.with_metadata({b"unit": unit[0].encode(), b"description": unit[1].encode()})
                             if unit else field)
    meta = dict(table.schema.metadata or {})
    meta.update(parquet_metadata())
    table = pa.Table.from_arrays(table.columns, schema=pa.schema(schema_fields, metadata=meta))
    pq.write_table(table, path)
