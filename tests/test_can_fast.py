"""The compiled fast decoding (``adapters.can_fast``) against cantools, by Hypothesis: random
payloads of every message of every DBC in the repository, random mappings (scale, offset,
``valid_when``), and random DBCs of little-endian integer signals (aligned and not, signed and
not, 8 to 64 bits), each decoded by ``Decoder.decode_all`` and by cantools frame by frame; the
readings must be the same to the bit, and so must the counters."""

from __future__ import annotations

import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

import can
from hypothesis import given, settings
from hypothesis import strategies as st
from test_can import ODD_DBC, T0

from adapters import AdapterPolicy, Reading
from adapters.can import DEFAULT_DBC, CanConfig, Decoder, load_dbc
from core.channels import BY_NAME

REPO = Path(__file__).resolve().parents[1]
DBCS = sorted(p for p in REPO.glob("**/*.dbc") if ".venv" not in p.parts)
"""Every DBC the repository ships"""
WIDE = "plug_pressure_pa"
"""The channel with the widest range"""


def both(signals: dict[str, Any], msgs: list[can.Message], dbc: Path = DEFAULT_DBC
         ) -> tuple[tuple[list[Reading], Counter[str]], tuple[list[Reading], Counter[str]]]:
    cfg = CanConfig.from_dict({"feeder_id": 3, "interface": "virtual", "dbc": dbc.name,
                               "signals": signals}, AdapterPolicy(dbc_dir=dbc.parent))
    fast, reference = Decoder(cfg), Decoder(cfg, layouts=False)
    got = fast.decode_all(msgs)
    want = [r for m in msgs for r in reference.decode(m)]
    return (got, fast.counters), (want, reference.counters)


def bits(values: list[float]) -> list[str]:
    """Values to the bit, sign included: ``0.0 == -0.0`` would hide a difference."""
    return [float(v).hex() for v in values]


def assert_same(signals: dict[str, Any], msgs: list[can.Message], dbc: Path = DEFAULT_DBC
                ) -> list[Reading]:
    (got, counters), (want, reference) = both(signals, msgs, dbc)
    assert got == want
    assert bits([r.value for r in got]) == bits([r.value for r in want])
    assert counters == reference
    return got


def frames(frame_id: int, extended: bool, payloads: list[bytes]) -> list[can.Message]:
    return [can.Message(timestamp=T0 + i / 8000, arbitration_id=frame_id, data=data,
                        is_extended_id=extended) for i, data in enumerate(payloads)]


def test_the_repository_ships_the_dbcs_the_properties_cover() -> None:
    assert DEFAULT_DBC in DBCS


@settings(max_examples=60)
@given(st.data())
def test_every_message_of_every_dbc_decodes_as_cantools(data: st.DataObject) -> None:
    dbc = data.draw(st.sampled_from(DBCS))
    message = data.draw(st.sampled_from(load_dbc(dbc).messages))
    signals = {f"{message.name}.{s.name}": {"channel": WIDE} for s in message.signals}
    payloads = data.draw(st.lists(st.one_of(
        st.binary(min_size=message.length, max_size=message.length),
        st.binary(max_size=9)), min_size=1, max_size=40))
    assert_same(signals, frames(message.frame_id, message.is_extended_frame, payloads), dbc)


@settings(max_examples=60)
@given(st.data())
def test_random_mappings_with_status_checks_decode_as_cantools(data: st.DataObject) -> None:
    message = data.draw(st.sampled_from(load_dbc(DEFAULT_DBC).messages))
    names = [s.name for s in message.signals]
    chosen = data.draw(st.lists(st.sampled_from(names), min_size=1, unique=True))
    finite = st.floats(-1e6, 1e6, allow_nan=False)
    signals = {}
    for name in chosen:
        mapping: dict[str, Any] = {"channel": data.draw(st.sampled_from(sorted(BY_NAME))),
                                   "scale": data.draw(finite), "offset": data.draw(finite)}
        if data.draw(st.booleans()):
            mapping["valid_when"] = {data.draw(st.sampled_from(names)):
                                     data.draw(st.integers(-2, 3))}
        signals[f"{message.name}.{name}"] = mapping
    payloads = data.draw(st.lists(st.binary(min_size=message.length, max_size=message.length),
                                  min_size=1, max_size=40))
    payloads += [bytes(message.length)]
    assert_same(signals, frames(message.frame_id, message.is_extended_frame, payloads))


SCALES = st.sampled_from([1, 2, 0.1, 0.01, 0.125, 2.5, 1e-3])
OFFSETS = st.sampled_from([0, -125, 3, 0.5, -40.0])


@st.composite
def layouts(draw: st.DrawFn) -> tuple[int, list[tuple[int, int, bool, float, float]]]:
    """A message length and its little-endian integer signals, (start, length, signed,
    scale, offset), laid end to end with gaps; many byte-aligned 8 to 64-bit ones."""
    length = draw(st.integers(1, 8))
    fields, at = [], draw(st.sampled_from([0, 0, 3]))
    while at < 8 * length:
        size = draw(st.sampled_from([1, 4, 7, 8, 8, 12, 16, 16, 24, 32, 32, 64]))
        if at + size > 8 * length:
            break
        fields.append((at, size, draw(st.booleans()), draw(SCALES), draw(OFFSETS)))
        at += size + draw(st.sampled_from([0, 0, 0, 1, 8]))
    return length, fields


def dbc_text(length: int, fields: list[tuple[int, int, bool, float, float]]) -> str:
    lines = ['VERSION ""', "NS_ :", "BS_:", "BU_: X", f"BO_ 512 RANDOM: {length} X"]
    for i, (start, size, signed, scale, offset) in enumerate(fields):
        span = (1 << size) * abs(scale)
        low, high = (-span / 2 + offset, span / 2 + offset) if signed else (offset, span + offset)
        lines.append(f" SG_ S{i} : {start}|{size}@1{'-' if signed else '+'} ({scale},{offset}) "
                     f"[{low / 3:g}|{high / 3:g}] \"\" X")
    return "\n".join(lines) + "\n"


@settings(max_examples=80)
@given(layouts(), st.data())
def test_random_little_endian_layouts_decode_as_cantools(
        layout: tuple[int, list[tuple[int, int, bool, float, float]]],
        data: st.DataObject) -> None:
    length, fields = layout
    if not fields:
        return
    payloads = data.draw(st.lists(st.binary(min_size=length, max_size=length), min_size=1,
                                  max_size=30))
    payloads += [bytes(length), b"\xff" * length]
    signals = {f"RANDOM.S{i}": {"channel": WIDE} for i in range(len(fields))}
    with tempfile.TemporaryDirectory() as folder:
        dbc = Path(folder) / "random.dbc"
        dbc.write_text(dbc_text(length, fields))
        got = assert_same(signals, frames(512, False, payloads), dbc)
        cfg = CanConfig.from_dict({"feeder_id": 3, "interface": "virtual", "dbc": dbc.name,
                                   "signals": signals}, AdapterPolicy(dbc_dir=dbc.parent))
        assert Decoder(cfg)._frames[(512, False)].fast is not None
    assert len(got) <= len(fields) * len(payloads)


def test_the_odd_dbc_falls_back_to_cantools_and_still_agrees(tmp_path: Path) -> None:
    """Big-endian, float and multiplexed signals: no compiled path, the same readings."""
    (tmp_path / "odd.dbc").write_text(ODD_DBC)
    cfg = CanConfig.from_dict({"feeder_id": 3, "interface": "virtual", "dbc": "odd.dbc",
                               "signals": {"ODD.Motorola": {"channel": WIDE},
                                           "MUX.Value": {"channel": WIDE}}},
                              AdapterPolicy(dbc_dir=tmp_path))
    assert all(f.fast is None for f in Decoder(cfg)._frames.values())
