"""``sensor_msgs/PointCloud2`` payloads <-> numpy columns, vectorised (no per-point Python).

A cloud's ``fields`` (name, offset, datatype, count), ``point_step``, ``row_step`` and endianness
describe a packed record; :func:`decode_fields` views the bytes as a numpy structured array and copies
the requested columns out as float64. :func:`encode_fields` is the inverse (simulators, tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: PointField datatype constants -> numpy type codes
DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
DATATYPE_OF = {code: datatype for datatype, code in DATATYPES.items()}


@dataclass(frozen=True)
class PointField:
    """One field of a cloud's point record (as ``sensor_msgs/PointField``)."""

    name: str
    offset: int
    datatype: int
    count: int = 1


class CloudError(ValueError):
    """A cloud whose layout or payload is inconsistent (the message is then skipped)."""


def record_dtype(fields: list[PointField], point_step: int, big_endian: bool) -> np.dtype:
    """The numpy structured dtype of one point record (only the first element of array fields)."""
    if point_step <= 0:
        raise CloudError(f"point_step {point_step} is not positive")
    order = ">" if big_endian else "<"
    names, formats, offsets = [], [], []
    for field in fields:
        if field.datatype not in DATATYPES:
            raise CloudError(f"field {field.name!r} has unknown datatype {field.datatype}")
        size = int(DATATYPES[field.datatype][1])
        if field.offset < 0 or field.offset + size * max(field.count, 1) > point_step:
            raise CloudError(f"field {field.name!r} (offset {field.offset}) does not fit in point_step {point_step}")
        if field.name in names:
            raise CloudError(f"field {field.name!r} appears twice")
        names.append(field.name)
        formats.append(order + DATATYPES[field.datatype])
        offsets.append(field.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def decode_fields(
    fields: list[PointField],
    data,
    width: int,
    height: int,
    point_step: int,
    row_step: int,
    big_endian: bool = False,
    names: list[str] | None = None,
) -> dict[str, np.ndarray]:
    """Columns ``{name: (N,) float64}`` of a cloud's ``names`` (default: every field), N = width * height.

    Only the named fields are checked and read, so a driver's extra fields never stop a cloud.

    Raises
    ------
    CloudError
        When the wanted fields' layout is inconsistent or ``data`` is shorter than the points it should hold.
    """
    by_name = {field.name: field for field in fields}
    wanted = list(names) if names is not None else [field.name for field in fields]
    missing = [name for name in wanted if name not in by_name]
    if missing:
        raise CloudError(f"no field {missing[0]!r}")
    repeated = sorted({f.name for f in fields if sum(g.name == f.name for g in fields) > 1} & set(wanted))
    if repeated:
        raise CloudError(f"field {repeated[0]!r} appears twice")
    dtype = record_dtype([by_name[name] for name in wanted], point_step, big_endian)
    width, height, count = int(width), int(height), int(width) * int(height)
    buffer = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
    if count == 0:
        return {name: np.zeros(0) for name in wanted}
    if row_step < width * point_step:
        raise CloudError(f"row_step {row_step} is less than width {width} x point_step {point_step}")
    needed = (height - 1) * row_step + width * point_step
    if len(buffer) < needed:
        raise CloudError(f"data holds {len(buffer)} bytes; {height} rows of {width} points (row_step {row_step}, point_step {point_step}) need {needed}")
    if height == 1 or row_step == width * point_step:
        packed = buffer[: count * point_step]
    else:  # rows padded to row_step (the last one may not be): drop the padding
        rows = np.lib.stride_tricks.as_strided(buffer, shape=(height, width * point_step), strides=(row_step, 1))
        packed = np.ascontiguousarray(rows).reshape(-1)
    records = np.frombuffer(packed, dtype=dtype, count=count)
    return {name: records[name].astype(np.float64) for name in wanted}


def encode_fields(columns: dict[str, np.ndarray], datatypes: dict[str, int], big_endian: bool = False) -> tuple[list[PointField], bytes, int]:
    """Pack columns into a cloud payload: (fields, data, point_step), fields in ``datatypes`` order, packed."""
    order = ">" if big_endian else "<"
    fields, formats, offset = [], [], 0
    for name, datatype in datatypes.items():
        fields.append(PointField(name, offset, datatype, 1))
        formats.append((name, order + DATATYPES[datatype]))
        offset += int(DATATYPES[datatype][1])
    count = len(next(iter(columns.values()))) if columns else 0
    records = np.zeros(count, dtype=np.dtype(formats))
    for name in datatypes:
        records[name] = columns[name]
    return fields, records.tobytes(), offset
