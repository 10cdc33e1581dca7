"""Readings: atomic batches, idempotent re-sends, downsampling in the database, bad input."""

from __future__ import annotations

import json
import statistics
from datetime import UTC, datetime, timedelta, timezone
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

T0 = datetime(2026, 12, 1, 8, 0, tzinfo=UTC)


def reading(feeder_id: int, seconds: float, channel: str, value: float,
            source: str = "http") -> dict[str, Any]:
    return {"feeder_id": feeder_id, "time": (T0 + timedelta(seconds=seconds)).isoformat(),
            "channel": channel, "value": value, "source": source}


def post(client: TestClient, headers: dict[str, str], items: list[dict[str, Any]]) -> Any:
    return client.post("/v1/readings", json={"readings": items}, headers=headers)


def raw(client: TestClient, headers: dict[str, str], fid: int, channel: str,
        **params: Any) -> list[dict[str, Any]]:
    query = {"channel": channel, "start": T0.isoformat(),
             "end": (T0 + timedelta(hours=2)).isoformat(), **params}
    r = client.get(f"/v1/feeders/{fid}/readings", params=query, headers=headers)
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    rows: list[dict[str, Any]] = body["points"] if body["points"] is not None \
        else body["buckets"]
    return rows


def test_batch_is_stored_and_resends_are_duplicates(client: TestClient, ingester: dict[str, str],
                                                    reader: dict[str, str],
                                                    feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    items = [reading(fid, i * 0.001, "reactor_pressure_pa", 2e5 + i) for i in range(500)]
    first = post(client, ingester, items)
    assert first.status_code == 200
    assert first.json() == {"received": 500, "stored": 500, "duplicates": 0, "conflicts": 0,
                            "conflict_items": [], "derived": 0, "not_derived": 0,
                            "not_derived_items": []}
    again = post(client, ingester, [*items[:100], reading(fid, 10.0, "reactor_pressure_pa", 1.0)])
    assert {k: again.json()[k] for k in ("received", "stored", "duplicates", "conflicts")} == {
        "received": 101, "stored": 1, "duplicates": 100, "conflicts": 0}
    points = raw(client, reader, fid, "reactor_pressure_pa")
    assert len(points) == 501 and points[0]["value"] == 2e5
    assert datetime.fromisoformat(points[1]["time"]) == T0 + timedelta(milliseconds=1)


def test_one_bad_item_stores_nothing_and_every_bad_item_is_listed(
        client: TestClient, ingester: dict[str, str], reader: dict[str, str],
        feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    future = (datetime.now(UTC) + timedelta(minutes=10)).isoformat()
    items = [reading(fid, 1, "reactor_pressure_pa", 2e5),
             reading(fid, 2, "screw_torque_nm", 5e7),           # out of range
             reading(999, 3, "screw_torque_nm", 10.0),          # unknown feeder
             reading(fid, 4, "torque_lbft", 10.0),              # unknown channel
             {**reading(fid, 5, "screw_speed_rad_s", 5.0), "time": future},
             reading(fid, 6, "screw_speed_rad_s", 5.0, source="telepathy")]
    bad = post(client, ingester, items)
    assert bad.status_code == 422
    listed = {(p["index"], p["field"]) for p in bad.json()["detail"]}
    assert listed == {(1, "body.readings[1].value"), (2, "body.readings[2].feeder_id"),
                      (3, "body.readings[3].channel"), (4, "body.readings[4].time"),
                      (5, "body.readings[5].source")}
    assert raw(client, reader, fid, "reactor_pressure_pa") == []


def test_schema_errors_carry_index_and_path(client: TestClient, ingester: dict[str, str],
                                            feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    naive = {**reading(fid, 1, "screw_torque_nm", 1.0), "time": "2026-12-01T08:00:00",
             "value": "NAN_MARK"}
    body = json.dumps({"readings": [reading(fid, 0, "screw_torque_nm", 1.0), naive]})
    body = body.replace('"NAN_MARK"', "NaN")
    r = client.post("/v1/readings", content=body, headers={**ingester,
                                                           "content-type": "application/json"})
    assert r.status_code == 422
    fields = {(p.get("index"), p["field"]) for p in r.json()["detail"]}
    assert (1, "body.readings[1].time") in fields and (1, "body.readings[1].value") in fields


def test_malformed_json_oversized_and_too_many(client: TestClient, ingester: dict[str, str],
                                               feeder: dict[str, Any]) -> None:
    broken = client.post("/v1/readings", content=b'{"readings": [', headers={
        **ingester, "content-type": "application/json"})
    assert broken.status_code == 422 and broken.json()["detail"][0]["field"].startswith("body")
    huge = client.post("/v1/readings", content=b" " * (5 * 1024 * 1024), headers={
        **ingester, "content-type": "application/json"})
    assert huge.status_code == 413
    many = [reading(feeder["id"], i * 1e-3, "screw_torque_nm", 1.0) for i in range(10_001)]
    r = post(client, ingester, many)
    assert r.status_code == 422 and "at most 10000" in r.json()["detail"][0]["reason"]


def test_motor_torque_is_converted_through_the_drive(client: TestClient,
                                                     ingester: dict[str, str],
                                                     reader: dict[str, str],
                                                     feeder: dict[str, Any]) -> None:
    r = post(client, ingester, [reading(feeder["id"], 1, "motor_torque_pct", 40.0)])
    assert r.json()["derived"] == 1
    (screw,) = raw(client, reader, feeder["id"], "screw_torque_nm")
    assert screw["value"] == pytest.approx(0.40 * feeder["rated_screw_torque_nm"], rel=1e-12)
    assert screw["source"] == "drive"
    (motor,) = raw(client, reader, feeder["id"], "motor_torque_pct")
    assert motor["value"] == 40.0 and motor["source"] == "http"


def test_downsampling_matches_a_direct_computation(client: TestClient, ingester: dict[str, str],
                                                   reader: dict[str, str],
                                                   feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    values = [((i * 37) % 101) * 1.5 for i in range(600)]
    post(client, ingester, [reading(fid, i * 0.5, "screw_torque_nm", v)
                            for i, v in enumerate(values)])
    buckets = raw(client, reader, fid, "screw_torque_nm", bucket="1m")
    assert len(buckets) == 5
    for k, b in enumerate(buckets):
        chunk = values[k * 120:(k + 1) * 120]
        assert datetime.fromisoformat(b["start"]) == T0 + timedelta(minutes=k)
        assert (b["min"], b["max"], b["count"]) == (min(chunk), max(chunk), 120)
        assert b["mean"] == pytest.approx(statistics.fmean(chunk), rel=1e-12)
    bad = client.get(f"/v1/feeders/{fid}/readings", params={"channel": "screw_torque_nm",
                                                             "bucket": "fast"}, headers=reader)
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "query.bucket"


def test_epoch_buckets_sit_on_whole_minutes_and_hold_only_the_window(
        client: TestClient, ingester: dict[str, str], reader: dict[str, str],
        feeder: dict[str, Any]) -> None:
    """A window from 08:00:20 to 08:03:10 in 1 min buckets on the epoch grid: 08:00 (holding
    only 08:00:20 on), 08:01, 08:02 and 08:03 (to 08:03:10), each equal to a direct computation
    over the readings in the window; anchored at the start instead, they begin at 08:00:20."""
    fid = feeder["id"]
    values = [((i * 37) % 101) * 1.5 for i in range(600)]
    post(client, ingester, [reading(fid, i * 0.5, "screw_torque_nm", v)
                            for i, v in enumerate(values)])
    start, end = T0 + timedelta(seconds=20), T0 + timedelta(seconds=190)
    query = {"channel": "screw_torque_nm", "start": start.isoformat(), "end": end.isoformat(),
             "bucket": "1m"}
    epoch = client.get(f"/v1/feeders/{fid}/readings", params={**query, "align": "epoch"},
                       headers=reader).json()
    assert epoch["align"] == "epoch" and epoch["bucket_s"] == 60.0
    times = [i * 0.5 for i in range(600)]
    for k, b in enumerate(epoch["buckets"]):
        chunk = [v for t, v in zip(times, values, strict=True)
                 if max(20, 60 * k) <= t < min(190, 60 * (k + 1))]
        assert datetime.fromisoformat(b["start"]) == T0 + timedelta(minutes=k)
        assert (b["min"], b["max"], b["count"]) == (min(chunk), max(chunk), len(chunk))
        assert b["mean"] == pytest.approx(statistics.fmean(chunk), rel=1e-12)
    assert [b["count"] for b in epoch["buckets"]] == [80, 120, 120, 20]
    anchored = client.get(f"/v1/feeders/{fid}/readings", params=query, headers=reader).json()
    assert anchored["align"] == "start"
    assert [datetime.fromisoformat(b["start"]) - start for b in anchored["buckets"]] == [
        timedelta(minutes=k) for k in range(3)]
    assert [b["count"] for b in anchored["buckets"]] == [120, 120, 100]
    bad = client.get(f"/v1/feeders/{fid}/readings", params={**query, "align": "clock"},
                     headers=reader)
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "query.align"
    raw_query = {k: v for k, v in query.items() if k != "bucket"}
    ignored = client.get(f"/v1/feeders/{fid}/readings", params={**raw_query, "align": "epoch"},
                         headers=reader)  # raw readings have no buckets to anchor
    assert ignored.status_code == 422
    assert ignored.json()["detail"] == [{"field": "query.align", "reason": "applies to buckets "
                                         "only: give a bucket too, or leave it out"}]
    plain = client.get(f"/v1/feeders/{fid}/readings", params=raw_query, headers=reader).json()
    assert len(plain["points"]) == 340 and plain["align"] is None


def test_epoch_buckets_are_counted_from_their_grid_line(
        client: TestClient, reader: dict[str, str], feeder: dict[str, Any]) -> None:
    """100,000 buckets of 1 s fit a window starting on a whole second; starting half a second
    later they need one more on the epoch grid, and are refused naming the bucket."""
    query = {"channel": "screw_torque_nm", "start": T0.isoformat(),
             "end": (T0 + timedelta(seconds=100_000)).isoformat(), "bucket": "1s",
             "align": "epoch"}
    url = f"/v1/feeders/{feeder['id']}/readings"
    assert client.get(url, params=query, headers=reader).status_code == 200
    shifted = {**query, "start": (T0 + timedelta(seconds=0.5)).isoformat(),
               "end": (T0 + timedelta(seconds=100_000.5)).isoformat()}
    assert client.get(url, params={**shifted, "align": "start"}, headers=reader
                      ).status_code == 200
    refused = client.get(url, params=shifted, headers=reader)
    assert refused.status_code == 422
    assert refused.json()["detail"][0]["field"] == "query.bucket"


junk = st.one_of(st.none(), st.booleans(), st.text(max_size=5), st.floats(allow_nan=True),
                 st.integers(-10**20, 10**20), st.lists(st.integers(), max_size=2))


@settings(max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(["feeder_id", "time", "channel", "value", "source", "extra"]),
       value=junk)
def test_every_invalid_item_is_rejected_cleanly(client: TestClient, ingester: dict[str, str],
                                                reader: dict[str, str], feeder: dict[str, Any],
                                                field: str, value: object) -> None:
    """Any junk in one field of one item: a 4xx naming readings[1], nothing stored; or, if the
    junk happens to be valid, a 200."""
    before = raw(client, reader, feeder["id"], "plug_pressure_pa")
    good = reading(feeder["id"], 1, "plug_pressure_pa", 1e5)
    item = {**reading(feeder["id"], 2, "plug_pressure_pa", 2e5), field: value}
    body = json.dumps({"readings": [good, item]})  # NaN / Infinity tokens included
    r = client.post("/v1/readings", content=body,
                    headers={**ingester, "content-type": "application/json"})
    assert r.status_code in (200, 422), r.text
    if r.status_code == 422:
        assert all(p.get("index") == 1 or "readings[1]" in p["field"]
                   for p in r.json()["detail"])
        assert raw(client, reader, feeder["id"], "plug_pressure_pa") == before


def test_a_different_value_for_a_stored_reading_is_a_conflict(
        client: TestClient, ingester: dict[str, str], reader: dict[str, str],
        feeder: dict[str, Any]) -> None:
    """Same feeder, channel and time: the same value is a harmless retry, another value a
    conflict, reported with the value that stands (in one batch, or re-sent later)."""
    fid = feeder["id"]
    batch = [reading(fid, 1, "reactor_pressure_pa", 2e5),
             reading(fid, 2, "reactor_pressure_pa", 3e5),
             reading(fid, 1, "reactor_pressure_pa", 2.5e5)]       # conflicts with item 0
    first = post(client, ingester, batch).json()
    assert (first["stored"], first["duplicates"], first["conflicts"]) == (2, 0, 1)
    assert first["conflict_items"] == [{
        "index": 2, "field": "body.readings[2].value", "feeder_id": fid,
        "channel": "reactor_pressure_pa", "time": "2026-12-01T08:00:01Z", "value": 2.5e5,
        "stored_value": 2e5}]
    resent = post(client, ingester, [reading(fid, 2, "reactor_pressure_pa", 3e5),    # retry
                                     reading(fid, 1, "reactor_pressure_pa", 2.1e5),  # conflict
                                     reading(fid, 3, "reactor_pressure_pa", 4e5)]).json()
    assert (resent["received"], resent["stored"], resent["duplicates"], resent["conflicts"]) \
        == (3, 1, 1, 1)
    assert [(c["index"], c["value"], c["stored_value"]) for c in resent["conflict_items"]] == [
        (1, 2.1e5, 2e5)]
    assert [p["value"] for p in raw(client, reader, fid, "reactor_pressure_pa")] == [
        2e5, 3e5, 4e5]


def test_conflicts_are_counted_all_and_listed_ten(client: TestClient, ingester: dict[str, str],
                                                  feeder: dict[str, Any]) -> None:
    items = [reading(feeder["id"], i, "screw_speed_rad_s", 1.0) for i in range(30)]
    post(client, ingester, items)
    changed = post(client, ingester, [{**r, "value": 2.0} for r in items]).json()
    assert (changed["stored"], changed["conflicts"], len(changed["conflict_items"])) == (0, 30, 10)


def test_screw_torque_not_derived_says_why(client: TestClient, ingester: dict[str, str],
                                          reader: dict[str, str],
                                          feeder: dict[str, Any]) -> None:
    """Measured screw torque and motor torque at one instant: the measured value is kept and
    the answer says the motor reading's screw torque was not derived."""
    fid = feeder["id"]
    r = post(client, ingester, [reading(fid, 1, "screw_torque_nm", 500.0),
                                reading(fid, 1, "motor_torque_pct", 40.0),
                                reading(fid, 2, "motor_torque_pct", 41.0)]).json()
    assert (r["stored"], r["derived"], r["not_derived"]) == (3, 1, 1)
    (item,) = r["not_derived_items"]
    assert item["index"] == 1 and "measured (http)" in item["reason"]
    assert [p["value"] for p in raw(client, reader, fid, "screw_torque_nm")] == [
        500.0, pytest.approx(0.41 * feeder["rated_screw_torque_nm"], rel=1e-12)]
    retry = post(client, ingester, [reading(fid, 2, "motor_torque_pct", 41.0)]).json()
    assert (retry["duplicates"], retry["not_derived"]) == (1, 0)  # a retry says nothing


@pytest.mark.parametrize(("field", "value"), [("value", "12.5"), ("value", True),
                                              ("value", "NaN"), ("feeder_id", "1"),
                                              ("feeder_id", True), ("feeder_id", 1.0)])
def test_numbers_only(client: TestClient, ingester: dict[str, str], feeder: dict[str, Any],
                      field: str, value: object) -> None:
    item = {**reading(feeder["id"], 1, "screw_torque_nm", 1.0), field: value}
    r = post(client, ingester, [item])
    assert r.status_code == 422
    assert r.json()["detail"][0] | {"reason": ""} == {"field": f"body.readings[0].{field}",
                                                      "index": 0, "reason": ""}


def test_schema_and_pipeline_errors_name_fields_alike(client: TestClient,
                                                      ingester: dict[str, str],
                                                      feeder: dict[str, Any]) -> None:
    """One form: a value the schema refuses and one the pipeline refuses are the same field."""
    schema = post(client, ingester, [reading(feeder["id"], 1, "screw_torque_nm", "x")])  # type: ignore[arg-type]
    pipeline = post(client, ingester, [reading(feeder["id"], 1, "screw_torque_nm", 5e7)])
    assert [(p["field"], p["index"]) for p in schema.json()["detail"]] == \
        [(p["field"], p["index"]) for p in pipeline.json()["detail"]] == \
        [("body.readings[0].value", 0)]


@pytest.mark.parametrize("offsets_h", [(2,), (-5.5,), (0, 1, -3)])
def test_times_in_any_offset_are_stored_at_their_instant(
        client: TestClient, ingester: dict[str, str], reader: dict[str, str],
        feeder: dict[str, Any], offsets_h: tuple[float, ...]) -> None:
    """One offset for a whole batch (the fast path) or several mixed: the same UTC instants."""
    fid = feeder["id"]
    moments = [T0 + timedelta(seconds=i * 0.25) for i in range(12)]
    items = [{"feeder_id": fid, "channel": "reactor_pressure_pa", "value": 2e5 + i,
              "time": m.astimezone(timezone(timedelta(hours=offsets_h[i % len(offsets_h)])))
              .isoformat()} for i, m in enumerate(moments)]
    assert post(client, ingester, items).json()["stored"] == 12
    points = raw(client, reader, fid, "reactor_pressure_pa")
    assert [datetime.fromisoformat(p["time"]) for p in points] == moments
    assert [p["value"] for p in points] == [2e5 + i for i in range(12)]


def test_a_key_twice_in_one_batch_is_stored_once(client: TestClient, ingester: dict[str, str],
                                                 reader: dict[str, str],
                                                 feeder: dict[str, Any]) -> None:
    """Within one batch too (PostgreSQL: the bulk COPY fails on the key, the batch is stored
    through the staging table): the first value stands, a repeat is a duplicate, another value
    a conflict; nothing is stored twice."""
    fid = feeder["id"]
    items = [reading(fid, i * 0.01, "reactor_pressure_pa", 2e5 + i) for i in range(20)]
    body = post(client, ingester, [*items, items[3], {**items[5], "value": 1.0}]).json()
    assert {k: body[k] for k in ("received", "stored", "duplicates", "conflicts")} == {
        "received": 22, "stored": 20, "duplicates": 1, "conflicts": 1}
    assert body["conflict_items"][0]["index"] == 21
    assert body["conflict_items"][0]["stored_value"] == 2e5 + 5
    points = raw(client, reader, fid, "reactor_pressure_pa")
    assert [p["value"] for p in points] == [2e5 + i for i in range(20)]
    again = post(client, ingester, [*items[10:], reading(fid, 5.0, "reactor_pressure_pa", 7.0)])
    assert {k: again.json()[k] for k in ("stored", "duplicates", "conflicts")} == {
        "stored": 1, "duplicates": 10, "conflicts": 0}


def test_a_key_twice_in_a_large_batch_is_stored_once_wherever_the_repeat_falls(
        client: TestClient, ingester: dict[str, str], reader: dict[str, str],
        feeder: dict[str, Any]) -> None:
    """SQLite stores a batch 500 rows to a statement, the rest row by row: a repeat within one
    statement, in a later statement and among the rest gives what a small batch gives (the
    first value stands; the same value a duplicate, another a conflict)."""
    fid = feeder["id"]
    items = [reading(fid, i * 0.01, "reactor_pressure_pa", 2e5 + i) for i in range(1200)]
    batch = [*items]
    batch[250] = items[3]  # the same statement as its first, the same value
    batch[700] = {**items[5], "value": 1.0}  # a later statement, another value
    batch += [items[260], {**items[1100], "value": 2.0}]  # among the rest
    body = post(client, ingester, batch).json()
    assert {k: body[k] for k in ("received", "stored", "duplicates", "conflicts")} == {
        "received": 1202, "stored": 1198, "duplicates": 2, "conflicts": 2}
    assert [(c["index"], c["stored_value"]) for c in body["conflict_items"]] == [
        (700, 2e5 + 5), (1201, 2e5 + 1100)]
    points = raw(client, reader, fid, "reactor_pressure_pa")
    assert [p["value"] for p in points] == [2e5 + i for i in range(1200) if i not in (250, 700)]
