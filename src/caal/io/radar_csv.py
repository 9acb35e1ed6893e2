"""Radar scan CSV files (``radar/<stamp_ns>.csv`` of sessions and recordings) <-> :class:`RadarScan`.

Columns are found by name in the header, in any order; unknown columns are ignored. A file holds either
``range_m, azimuth_rad, elevation_rad`` or ``x_m, y_m, z_m`` (radar frame), and optionally
``velocity_mps`` (radial Doppler), ``velocity_compensated_mps`` and one strength column: ``rcs_dbsm``,
``power_db`` or ``intensity``.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.model import RadarScan

SPHERICAL_COLUMNS = ("range_m", "azimuth_rad", "elevation_rad")
#: farther than any automotive radar reports, m: a scan reaching it is in other units
MAX_RANGE_M = 2000.0
CARTESIAN_COLUMNS = ("x_m", "y_m", "z_m")
STRENGTH_COLUMNS = ("rcs_dbsm", "power_db", "intensity")
#: the header caal writes (DESIGN.md)
DEFAULT_HEADER = SPHERICAL_COLUMNS + ("velocity_mps", "rcs_dbsm")


def _stamp(path: Path) -> int | None:
    try:
        return int(path.stem)
    except ValueError:
        return None


def _first_bad_value(rows: list[tuple[int, str]], header: list[str]) -> str | None:
    """Where a CSV body stops being numbers: "line N: ..." in the file's own line numbers."""
    for number, line in rows:
        fields = line.split(",")
        if len(fields) != len(header):
            return f"line {number} has {len(fields)} values, the header names {len(header)} columns"
        for name, field in zip(header, fields):
            try:
                float(field)
            except ValueError:
                return f"line {number}, column {name}: {field.strip()!r} is not a number"
    return None


def read_radar_csv(path: str | Path) -> RadarScan:
    """Read one scan; its frame id is the file stem, its stamp the stem when it is an integer (ns).

    Raises
    ------
    CaalError
        Unreadable file, no coordinate columns, ragged or non-numeric rows, NaN/inf, negative range.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8-sig") as handle:  # -sig: a spreadsheet's byte-order mark is not part of the header
            header = [h.strip() for h in handle.readline().strip().split(",")]
            body = handle.read()
    except OSError as exc:
        raise CaalError(f"cannot read: {exc.strerror}", path) from exc
    except UnicodeDecodeError as exc:
        raise CaalError("not a text CSV file", path) from exc
    column = {name: k for k, name in enumerate(header)}
    if all(c in column for c in SPHERICAL_COLUMNS):
        coordinates, spherical = SPHERICAL_COLUMNS, True
    elif all(c in column for c in CARTESIAN_COLUMNS):
        coordinates, spherical = CARTESIAN_COLUMNS, False
    else:
        raise CaalError(f"unexpected header {','.join(header)!r} (expected {','.join(SPHERICAL_COLUMNS)} or {','.join(CARTESIAN_COLUMNS)}, "
                        "then velocity_mps and rcs_dbsm)", path)
    rows = [(number, line) for number, line in enumerate(body.splitlines(), start=2) if line.strip()]
    values = np.zeros((0, len(header)))
    if rows:
        try:
            values = np.loadtxt([line for _, line in rows], delimiter=",", dtype=float, ndmin=2)
        except ValueError as exc:
            raise CaalError(_first_bad_value(rows, header) or f"malformed CSV: {str(exc).splitlines()[0]}", path) from exc
        if values.shape[1] != len(header):
            raise CaalError(f"expected {len(header)} columns, got {values.shape[1]}", path)
        if not np.all(np.isfinite(values)):
            bad = int(np.argwhere(~np.isfinite(values))[0, 0]) + 2
            raise CaalError(f"NaN or inf on line {bad}", path)

    def get(name: str):
        return values[:, column[name]] if name in column else None

    strength_name = next((name for name in STRENGTH_COLUMNS if name in column), None)
    columns = {
        "velocity_mps": get("velocity_mps"),
        "velocity_compensated_mps": get("velocity_compensated_mps"),
        "strength": None if strength_name is None else get(strength_name),
        "strength_kind": strength_name,
        "source": str(path),
    }
    points = values[:, [column[c] for c in coordinates]]
    far = float(np.max(points[:, 0] if spherical else np.linalg.norm(points, axis=1))) if len(points) else 0.0
    if far > MAX_RANGE_M:
        raise CaalError(f"points reach {far:.4g} m, farther than any automotive radar sees (the columns are metres): millimetres? "
                        "divide by 1000", path)
    if spherical:
        if np.any(points[:, 0] < 0):
            raise CaalError("negative range_m", path)
        return RadarScan.from_spherical(path.stem, _stamp(path), points, **columns)
    return RadarScan.from_cartesian(path.stem, _stamp(path), points, **columns)


def radar_csv_text(scan: RadarScan, cartesian: bool = False, fmt: str = "%.17g") -> str:
    """CSV text of a scan: spherical (default) or Cartesian coordinates, then velocity and strength columns.

    The default format writes every float64 exactly (``read(write(scan))`` gives the same numbers).
    """
    names = list(CARTESIAN_COLUMNS if cartesian else SPHERICAL_COLUMNS)
    parts = [scan.xyz_radar_m if cartesian else scan.spherical]
    for name, values in (("velocity_mps", scan.velocity_mps), ("velocity_compensated_mps", scan.velocity_compensated_mps)):
        if values is not None:
            names.append(name)
            parts.append(values[:, None])
    if scan.strength is not None:
        names.append(scan.strength_kind)
        parts.append(scan.strength[:, None])
    buffer = io.StringIO()
    np.savetxt(buffer, np.hstack(parts).reshape(-1, len(names)), delimiter=",", header=",".join(names), comments="", fmt=fmt)
    return buffer.getvalue()
