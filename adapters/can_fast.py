"""One mapped CAN message's fast decoding, compiled to a Python function when the decoder is
built: the replay's innermost step, decode a frame and make its readings.

A frame's signals are little-endian integers at known bits (:class:`FastField`); those that are
byte-aligned 8, 16, 32 or 64-bit integers come out of one ``struct.Struct`` unpack, the rest
from the frame read as one integer, shifted and masked. The function then does, in line, what
``Decoder._value`` does (``valid_when`` raw values, the DBC's range, the mapping's scale and
offset, the channel's range), with the same float operations in the same order, so every value
is the one cantools' path gives, to the bit. At the first doubt it returns None and the frame
takes cantools' path, which counts why. Generated source, not a loop over plans: a frame costs
one call and no per-signal Python frames.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from core.reading import Reading

FastDecode = Callable[[Any, float], tuple[Reading, ...] | None]
"""(frame data, timestamp [s]) → the frame's readings, or None: decode it by cantools"""

_STRUCT_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
                 (32, False): "I", (32, True): "i", (64, False): "Q", (64, True): "q"}


@dataclass(frozen=True, slots=True)
class FastField:
    """A little-endian integer signal: ``length`` bits from bit ``start``; raw → physical as
    cantools' conversion does it (``raw * scale + offset``, the same Python numbers)."""

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float

    @property
    def struct_code(self) -> str | None:
        """Its ``struct`` format code, if it is a whole aligned integer; else None."""
        if self.start % 8:
            return None
        return _STRUCT_CODES.get((self.length, self.signed))


@dataclass(frozen=True, slots=True)
class FastTarget:
    """One reading of the frame: a field's physical value within ``dbc_low``..``dbc_high``,
    times ``scale`` plus ``offset``, within the channel's range, when every ``checks`` field
    holds its raw value."""

    channel: str
    field: FastField
    dbc_low: float
    dbc_high: float
    scale: float
    offset: float
    channel_low: float
    channel_high: float
    checks: tuple[tuple[FastField, int], ...]


def compile_frame(length: int, targets: Sequence[FastTarget], feeder_id: int,
                  source: str) -> FastDecode:
    """The fast decoding of a ``length``-byte frame carrying ``targets``, in their order."""
    fields = _fields_of(targets)
    env: dict[str, Any] = {"_new": tuple.__new__, "_Reading": Reading, "_isfinite": math.isfinite,
                           "_from_bytes": int.from_bytes, "_fromtimestamp": datetime.fromtimestamp,
                           "_UTC": UTC, "_fid": feeder_id, "_src": source}
    lines = ["def fast(data, timestamp):", f"    if len(data) != {length}:", "        return None"]
    lines += _unpacking(fields, length, env)
    for i, target in enumerate(targets):
        lines += _target_lines(i, target, fields, env)
    lines.append("    moment = _fromtimestamp(timestamp, _UTC)")
    made = ", ".join(f"_new(_Reading, (_fid, moment, ch{i}, v{i}, _src))"
                     for i in range(len(targets)))
    lines.append(f"    return ({made},)")
    namespace: dict[str, Any] = {}
    exec(compile("\n".join(lines), f"<fast decoding of a {length}-byte frame>", "exec"),
         env, namespace)
    fast: FastDecode = namespace["fast"]
    return fast


def _fields_of(targets: Sequence[FastTarget]) -> dict[str, tuple[int, FastField]]:
    """Every field the targets read, once each, numbered: name → (index, field)."""
    fields: dict[str, tuple[int, FastField]] = {}
    for target in targets:
        for field in (target.field, *(check for check, _ in target.checks)):
            fields.setdefault(field.name, (len(fields), field))
    return fields


def _unpacking(fields: dict[str, tuple[int, FastField]], length: int,
               env: dict[str, Any]) -> list[str]:
    """Lines that set ``r<i>`` to each field's raw value."""
    aligned = sorted(((f.start // 8, i, f) for i, f in fields.values()
                      if f.struct_code is not None and (f.start + f.length) // 8 <= length),
                     key=lambda a: a[0])
    lines, fmt, at, names = [], "<", 0, []
    for byte, i, field in aligned:
        if byte < at:  # overlapping fields: the shift and mask below reads this one
            continue
        fmt += f"{byte - at}x" if byte > at else ""
        fmt += str(field.struct_code)
        at = byte + field.length // 8
        names.append(f"r{i}")
    if names:
        env["_unpack"] = struct.Struct(fmt + (f"{length - at}x" if length > at else "")).unpack
        lines.append(f"    {', '.join(names)}, = _unpack(data)")
    rest = [(i, f) for i, f in fields.values() if f"r{i}" not in names]
    if rest:
        lines.append("    word = _from_bytes(data, 'little')")
    for i, field in rest:
        mask = (1 << field.length) - 1
        lines.append(f"    r{i} = (word >> {field.start}) & {mask}")
        if field.signed:
            lines.append(f"    r{i} -= (r{i} & {1 << (field.length - 1)}) << 1")
    return lines


def _target_lines(i: int, target: FastTarget, fields: dict[str, tuple[int, FastField]],
                  env: dict[str, Any]) -> list[str]:
    """Lines that set ``v<i>`` to the target's value, or return None."""
    index, field = fields[target.field.name]
    constants = {"fs": field.scale, "fo": field.offset, "lo": target.dbc_low,
                 "hi": target.dbc_high, "sc": target.scale, "of": target.offset,
                 "clo": target.channel_low, "chi": target.channel_high, "ch": target.channel}
    env.update({f"{name}{i}": value for name, value in constants.items()})
    lines = []
    for k, (check, wanted) in enumerate(target.checks):
        env[f"w{i}_{k}"] = wanted
        lines += [f"    if r{fields[check.name][0]} != w{i}_{k}:", "        return None"]
    # NaN and ±inf fail a comparison with finite bounds; with an open bound, test for them
    finite = "" if math.isfinite(target.dbc_low) and math.isfinite(target.dbc_high) \
        else f"_isfinite(p{i}) and "
    lines += [f"    p{i} = float(r{index} * fs{i} + fo{i})",
              f"    if not ({finite}lo{i} <= p{i} <= hi{i}):", "        return None",
              f"    v{i} = p{i} * sc{i} + of{i}",
              f"    if not clo{i} <= v{i} <= chi{i}:", "        return None"]
    return lines


__all__ = ["FastDecode", "FastField", "FastTarget", "compile_frame"]
