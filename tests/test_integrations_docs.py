"""docs/integrations.md says what the code does: every metric exposed is documented (and nothing
else), the register map and rule bits are the code's, every integration setting is there."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from service.integrations.modbus import REGISTERS, RULE_BITS
from service.settings import Settings
from test_deploy import exposed_names

DOC = (Path(__file__).resolve().parents[1] / "docs" / "integrations.md").read_text()
INTEGRATION_PREFIXES = ("integrations_", "opcua_", "modbus_", "mqtt_")
"""The settings the integrations add (every one must be in docs/integrations.md)"""


def test_every_exposed_metric_is_documented_and_only_those(client: TestClient,
                                                           reader: dict[str, str],
                                                           feeder: dict[str, Any]) -> None:
    text = client.get("/metrics", headers=reader).text
    families = {f for f in exposed_names(text) if not re.search(r"_(bucket|count|sum|created)$", f)}
    families = {f for f in families if f + "_total" not in families}
    documented = set(re.findall(r"`(plugwatch_[a-z_]+)", DOC))
    assert families <= documented, sorted(families - documented)
    assert documented <= exposed_names(text), sorted(documented - exposed_names(text))


def test_register_map_and_rule_bits_are_the_code_s() -> None:
    for r in REGISTERS:
        offsets = f"{r.offset}–{r.offset + 1}" if r.kind == "float32" else str(r.offset)
        assert re.search(rf"^\| {offsets} \| `{r.name}` \| {r.kind} \|", DOC, re.M), r.name
    for bit, rule in enumerate(RULE_BITS):
        assert f"| {bit} | `{rule}` |" in DOC, rule


def test_every_integration_setting_is_documented() -> None:
    ours = [name for name in Settings.model_fields if name.startswith(INTEGRATION_PREFIXES)]
    assert len(ours) >= 10
    missing = [f"PLUGWATCH_{name.upper()}" for name in ours
               if f"PLUGWATCH_{name.upper()}" not in DOC]
    assert not missing, missing
