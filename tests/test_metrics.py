"""GET /metrics: the exposition parsed with prometheus_client's own parser, every figure checked
against what was posted (and the REST API's view of the same data), on both engines."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from collections import defaultdict
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from adapters.simulator import PlantConfig, SimulatorAdapter
from alarm_fixtures import UNIT_NM_PER_PA, healthy, iso, post
from conftest import DRIVE_JSON
from core.channels import NAMES
from service.integrations.metrics import CHANNEL_METRICS
from service.predictions import unit_result
from service.runtime import Runtime

Samples = dict[str, dict[frozenset[tuple[str, str]], float]]
RATED_NM = DRIVE_JSON["motor_rated_torque_nm"] * DRIVE_JSON["gear_ratio"] * \
    DRIVE_JSON["drive_efficiency"]


def scrape(client: TestClient, headers: dict[str, str]) -> Samples:
    r = client.get("/metrics", headers=headers)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    found: Samples = defaultdict(dict)
    for family in text_string_to_metric_families(r.text):
        for sample in family.samples:
            found[sample.name][frozenset(sample.labels.items())] = sample.value
    return found


def one(samples: Samples, name: str, **labels: str) -> float:
    wanted = set(labels.items())
    matches = [v for k, v in samples[name].items() if wanted <= k]
    assert len(matches) == 1, f"{name}{labels}: {matches}"
    return matches[0]


def now_iso(ago_s: float) -> str:
    return (datetime.now(UTC) - timedelta(seconds=ago_s)).isoformat()


def test_every_channel_has_a_metric_in_base_units() -> None:
    assert set(CHANNEL_METRICS) == set(NAMES)


def test_feeder_state_matches_what_was_posted(client: TestClient, reader: dict[str, str],
                                              ingester: dict[str, str],
                                              calibrated: dict[str, Any]) -> None:
    fid, k = str(calibrated["id"]), calibrated["calibration"]["k"]
    spread = calibrated["calibration"]["spread"]
    torque, pressure = 3000.0, 2.6e5
    r = client.post("/v1/readings", headers=ingester, json={"readings": [
        {"feeder_id": calibrated["id"], "time": now_iso(2), "channel": "reactor_pressure_pa",
         "value": pressure},
        {"feeder_id": calibrated["id"], "time": now_iso(1), "channel": "screw_torque_nm",
         "value": torque}]})
    assert r.status_code == 200, r.text
    prediction = client.get(f"/v1/feeders/{fid}/prediction", headers=reader).json()["result"]
    m = scrape(client, reader)

    assert one(m, "plugwatch_screw_torque_newton_meters", feeder_id=fid) == torque
    assert one(m, "plugwatch_reactor_pressure_pascals", feeder_id=fid) == pressure
    age = one(m, "plugwatch_reading_age_seconds", feeder_id=fid, channel="screw_torque_nm")
    assert 1.0 <= age < 30.0
    # expected torque: k × model torque per Pa × reactor pressure (the alarm rules' definition)
    expected = one(m, "plugwatch_expected_screw_torque_newton_meters", feeder_id=fid)
    assert expected == pytest.approx(k * UNIT_NM_PER_PA * pressure, rel=1e-9)
    assert expected == pytest.approx(k * prediction["torque_nm"]["total"], rel=1e-9)
    # the band: the one the alarm rules use, as GET /v1/feeders/{id}/band reports it
    band = client.get(f"/v1/feeders/{fid}/band", headers=reader).json()
    assert band["k"] == k and band["spread"] == spread
    assert one(m, "plugwatch_screw_torque_band_high_newton_meters", feeder_id=fid) == \
        pytest.approx(expected * band["upper_ratio"], rel=1e-9) == band["upper_torque_nm"]
    assert one(m, "plugwatch_screw_torque_band_low_newton_meters", feeder_id=fid) == \
        pytest.approx(expected * band["lower_ratio"], rel=1e-9) == band["lower_torque_nm"]
    assert band["lower_ratio"] < 1.0 < band["upper_ratio"]
    assert one(m, "plugwatch_screw_torque_expected_ratio", feeder_id=fid) == \
        pytest.approx(torque / expected, rel=1e-9)
    assert one(m, "plugwatch_screw_torque_load_ratio", feeder_id=fid) == \
        pytest.approx(torque / RATED_NM, rel=1e-9)
    # plug pressure: the model's peak at this pressure (REST), inferred = peak × measured/expected
    peak = one(m, "plugwatch_predicted_plug_pressure_pascals", feeder_id=fid)
    assert peak == pytest.approx(prediction["peak_pressure_pa"], rel=1e-9)
    assert one(m, "plugwatch_inferred_plug_pressure_pascals", feeder_id=fid) == \
        pytest.approx(peak * torque / expected, rel=1e-9)
    assert one(m, "plugwatch_calibration_factor_ratio", feeder_id=fid) == pytest.approx(k)


def test_ingest_counters_count_each_outcome(client: TestClient, reader: dict[str, str],
                                            ingester: dict[str, str],
                                            feeder: dict[str, Any]) -> None:
    def batch(*values: float, feeder_id: int = feeder["id"]) -> list[dict[str, Any]]:
        return [{"feeder_id": feeder_id, "time": now_iso(10 - i), "channel": "screw_torque_nm",
                 "value": v} for i, v in enumerate(values)]

    before = scrape(client, reader)
    first = batch(100.0, 200.0, 300.0)
    assert client.post("/v1/readings", headers=ingester, json={"readings": first}).json()[
        "stored"] == 3
    again = client.post("/v1/readings", headers=ingester, json={"readings": first[:2]})
    assert again.json()["duplicates"] == 2
    changed = client.post("/v1/readings", headers=ingester,
                          json={"readings": [{**first[2], "value": 301.0}]})
    assert changed.json()["conflicts"] == 1
    bad = client.post("/v1/readings", headers=ingester,
                      json={"readings": batch(1.0, 2.0, feeder_id=2**31 - 2)})
    assert bad.status_code == 422
    after = scrape(client, reader)

    def delta(name: str, **labels: str) -> float:
        return one(after, name, **labels) - (one(before, name, **labels)
                                             if before.get(name) else 0.0)

    assert delta("plugwatch_ingest_readings_received_total") == 3 + 2 + 1 + 2
    assert delta("plugwatch_ingest_readings_stored_total") == 3
    assert delta("plugwatch_ingest_readings_duplicate_total") == 2
    assert delta("plugwatch_ingest_readings_conflict_total") == 1
    assert delta("plugwatch_ingest_readings_rejected_total") == 2
    assert delta("plugwatch_ingest_batches_total", result="stored") == 3
    assert delta("plugwatch_ingest_batches_total", result="rejected") == 1
    assert delta("plugwatch_ingest_batch_duration_seconds_count") == 4
    assert one(after, "plugwatch_ingest_batch_duration_seconds_bucket", le="+Inf") == \
        one(after, "plugwatch_ingest_batch_duration_seconds_count")


def test_alarms_and_outbox_match_the_database(client: TestClient, reader: dict[str, str],
                                              admin: dict[str, str], ingester: dict[str, str],
                                              feeder: dict[str, Any]) -> None:
    hook = client.post("/v1/webhooks", headers=admin,
                       json={"url": "http://127.0.0.1:9/never", "format": "plugwatch"})
    assert hook.status_code == 201, hook.text
    seize = [{"feeder_id": feeder["id"], "time": now_iso(5 - i), "channel": "screw_torque_nm",
              "value": 0.99 * RATED_NM} for i in range(4)]
    assert client.post("/v1/readings", headers=ingester, json={"readings": seize}).status_code \
        == 200
    alarms = client.get("/v1/alarms", headers=reader, params={"include_normal": True}).json()
    deliveries = client.get(f"/v1/webhooks/{hook.json()['id']}/deliveries",
                            headers=admin).json()
    m = scrape(client, reader)

    assert any(a["rule"] == "seizure_torque_high_high" and a["active"] for a in alarms)
    for a in alarms:
        n = sum(1 for b in alarms if (b["state"], b["priority"]) == (a["state"], a["priority"]))
        assert one(m, "plugwatch_alarms", state=a["state"], priority=a["priority"]) == n
    critical = sum(1 for a in alarms if a["active"] and a["priority"] == "critical")
    assert one(m, "plugwatch_feeder_alarms_active", feeder_id=str(feeder["id"]),
               priority="critical") == critical >= 1
    assert one(m, "plugwatch_outbox_messages", status="pending") == len(deliveries) >= 1
    assert one(m, "plugwatch_webhook_delivery_attempts_total", outcome="success") == 0


def test_adapter_and_model_counters(client: TestClient, reader: dict[str, str],
                                    feeder: dict[str, Any]) -> None:
    runtime: Runtime = client.app.state.plugwatch  # type: ignore[attr-defined]
    adapter = SimulatorAdapter(runtime.sink(), scenario="steady", duration_s=5.0, speed=0.0,
                               config=PlantConfig(feeder_id=feeder["id"], seed=3))
    adapter.run(threading.Event())
    labels = {"adapter": "simulator", "feeder_id": str(feeder["id"])}
    before = scrape(client, reader)["plugwatch_adapter_readings_total"]
    counted = sum(v for k, v in before.items() if set(labels.items()) <= k)
    runtime.adapters.setdefault(feeder["id"], []).append(adapter)
    assert client.get(f"/v1/feeders/{feeder['id']}/prediction", headers=reader).status_code \
        == 200
    info = unit_result.cache_info()  # the scrape's own lookups come after its counters' copy
    m = scrape(client, reader)
    assert one(m, "plugwatch_adapter_readings_total", **labels) - counted == \
        adapter.counters["received"] > 0
    assert one(m, "plugwatch_model_evaluations_total") == info.misses >= 1
    assert one(m, "plugwatch_model_cache_hits_total") == info.hits


INGEST_ONE = """
import sys
from datetime import UTC, datetime
from core.reading import Reading
from service.runtime import build_runtime
from service.settings import Settings
runtime = build_runtime(Settings(database_url=sys.argv[1]))
now = datetime.now(UTC)
runtime.pipeline.ingest([Reading(int(sys.argv[2]), now.replace(microsecond=i), "screw_torque_nm",
                                 10.0 + i, "http") for i in range(int(sys.argv[3]))])
"""


def test_multiprocess_mode_sums_every_worker(client: TestClient, reader: dict[str, str],
                                             feeder: dict[str, Any], db_url: str,
                                             tmp_path: Path) -> None:
    """Two worker processes ingest with PROMETHEUS_MULTIPROC_DIR set; a third process's scrape
    counts both."""
    env = {**os.environ, "PROMETHEUS_MULTIPROC_DIR": str(tmp_path)}
    for n in (3, 4):
        subprocess.run([sys.executable, "-c", INGEST_ONE, db_url, str(feeder["id"]), str(n)],
                       env=env, check=True, timeout=60)
    scraper = ("import sys\nfrom service.integrations.metrics import render\n"
               "from service.runtime import build_runtime\nfrom service.settings import Settings\n"
               "sys.stdout.write(render(build_runtime(Settings(database_url=sys.argv[1])))"
               ".decode())\n")
    text = subprocess.run([sys.executable, "-c", scraper, db_url], env=env, check=True,
                          timeout=60, capture_output=True, text=True).stdout
    values = {s.name: s.value for f in text_string_to_metric_families(text) for s in f.samples
              if not s.labels}
    assert values["plugwatch_ingest_readings_stored_total"] == 7
    assert values["plugwatch_ingest_batch_duration_seconds_count"] == 2


def test_a_new_calibration_shows_at_the_next_scrape(client: TestClient, reader: dict[str, str],
                                                    admin: dict[str, str],
                                                    ingester: dict[str, str],
                                                    calibrated: dict[str, Any]) -> None:
    """The scrape caches each feeder's alarm state; a new calibration must not be missed. A
    calibration holds from its window's end in the readings' time, so a reading after the
    window puts it in force."""
    fid = calibrated["id"]
    post(client, ingester, fid, healthy(600, 605))
    before = one(scrape(client, reader), "plugwatch_calibration_factor_ratio", feeder_id=str(fid))
    post(client, ingester, fid, healthy(605, 1200, factor=1.2))
    r = client.post(f"/v1/feeders/{fid}/calibration", headers=admin,
                    json={"start": iso(605), "end": iso(1200)})
    assert r.status_code == 201, r.text
    post(client, ingester, fid, healthy(1200, 1205, factor=1.2))
    after = one(scrape(client, reader), "plugwatch_calibration_factor_ratio", feeder_id=str(fid))
    assert before == calibrated["calibration"]["k"]
    assert after == r.json()["k"] == pytest.approx(1.2 * before, rel=0.02)
