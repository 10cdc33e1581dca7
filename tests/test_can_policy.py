"""What a CAN adapter's configuration may reach: a DBC inside the configured directory only, bus
options the interface knows only, and no frame timed where the service would refuse it."""

from __future__ import annotations

import shutil
import struct
import time
from collections import Counter
from pathlib import Path
from typing import Any

import can
import pytest
from fastapi.testclient import TestClient

from adapters import AdapterConfigError, AdapterPolicy
from adapters.can import DEFAULT_DBC, DEMO_SIGNALS, CanConfig, Decoder
from adapters.sim_can import demo_can_config
from conftest import make_key
from core.limits import FUTURE_TOLERANCE_S
from service.api.app import create_app
from service.runtime import build_runtime
from service.settings import Settings


def config(**overrides: Any) -> dict[str, Any]:
    return {"feeder_id": 1, "interface": "virtual", "channel": "policy-test",
            "signals": DEMO_SIGNALS, **overrides}


@pytest.mark.parametrize("dbc", ["/etc/passwd", "../can.py", "../../README.md",
                                 str(DEFAULT_DBC.parent.parent / "can.py")])
def test_a_dbc_outside_the_directory_is_refused(dbc: str) -> None:
    with pytest.raises(AdapterConfigError, match="must lie in the DBC directory"):
        CanConfig.from_dict(config(dbc=dbc))


def test_a_dbc_inside_the_configured_directory_is_taken(tmp_path: Path) -> None:
    shutil.copy(DEFAULT_DBC, tmp_path / "plant.dbc")
    (tmp_path / "link.dbc").symlink_to(DEFAULT_DBC)  # a link out of the directory
    policy = AdapterPolicy(dbc_dir=tmp_path)
    assert CanConfig.from_dict(config(dbc="plant.dbc"), policy).resolved_dbc == \
        (tmp_path / "plant.dbc").resolve()
    assert CanConfig.from_dict(config(dbc=str(tmp_path / "plant.dbc")), policy).dbc
    with pytest.raises(AdapterConfigError, match="must lie in the DBC directory"):
        CanConfig.from_dict(config(dbc="link.dbc"), policy)
    with pytest.raises(AdapterConfigError, match="must lie in the DBC directory"):
        CanConfig.from_dict(config(dbc=str(tmp_path / "plant.dbc")))  # default: the shipped
    assert CanConfig.from_dict(config(), policy).resolved_dbc == DEFAULT_DBC


@pytest.mark.parametrize(("interface", "options", "match"), [
    ("virtual", {"bustype": "socketcan"}, "bustype: not an option of this interface"),
    ("virtual", {"rx_queue_size": "5"}, "rx_queue_size: must be a boolean or an integer"),
    ("socketcan", {"port": 1}, "port: not an option"),
    ("udp_multicast", {"interface": "kvaser"}, "interface: not an option"),
    ("udp_multicast", {"hop_limit": 1.5}, "hop_limit: must be a boolean or an integer"),
])
def test_bus_options_are_the_interfaces_own(interface: str, options: dict[str, Any],
                                            match: str) -> None:
    channel = "239.74.163.2" if interface == "udp_multicast" else "can0"
    with pytest.raises(AdapterConfigError, match=match):
        CanConfig.from_dict(config(interface=interface, channel=channel, bus_options=options))
    known = {"virtual": {"rx_queue_size": 64, "receive_own_messages": False},
             "socketcan": {"fd": True}, "udp_multicast": {"port": 43113}}[interface]
    assert CanConfig.from_dict(config(interface=interface, channel=channel,
                                      bus_options=known)).bus_options == known


def test_the_api_refuses_a_dbc_outside_the_directory(db_url: str, tmp_path: Path,
                                                     feeder: dict[str, Any]) -> None:
    """A feeder's adapters come over the API: with PLUGWATCH_CAN_DBC_DIR set, its DBC must
    lie there."""
    shutil.copy(DEFAULT_DBC, tmp_path / "plant.dbc")
    settings = Settings(database_url=db_url, data_dir=tmp_path, can_dbc_dir=tmp_path)
    runtime = build_runtime(settings)
    base = {k: v for k, v in demo_can_config(feeder["id"], "virtual", "x").items()
            if k != "feeder_id"}
    with TestClient(create_app(runtime)) as client:
        admin = make_key(settings, "admin")
        url = f"/v1/feeders/{feeder['id']}"
        bad = client.patch(url, headers=admin, json={"adapters": [
            {"type": "can", "config": {**base, "dbc": "/etc/passwd"}}]})
        assert bad.status_code == 422
        assert bad.json()["detail"][0]["field"] == "body.adapters[0].config.dbc"
        assert "must lie in the DBC directory" in bad.json()["detail"][0]["reason"]
        ok = client.patch(url, headers=admin, json={"adapters": [
            {"type": "can", "config": {**base, "dbc": "plant.dbc"}}]})
        assert ok.status_code == 200, ok.text
    runtime.close()


def test_frames_timed_ahead_of_the_clock_are_bad_timestamps() -> None:
    """A frame more than the service's tolerance ahead would be refused by the service: the
    decoder counts it as bad_timestamp instead of sending it."""
    counters: Counter[str] = Counter()
    decoder = Decoder(CanConfig.from_dict(config()), counters)
    now = time.time()
    data = struct.pack("<hI", 540, 560_000)
    for stamp in (now, now + FUTURE_TOLERANCE_S - 5, now + FUTURE_TOLERANCE_S + 60, 1.0):
        decoder.decode(can.Message(timestamp=stamp, arbitration_id=0x281,
                                   is_extended_id=False, data=data))
    assert counters["bad_timestamp"] == 2 and counters["readings_decoded"] == 2
