"""The lifecycle checked against ISA-18.2 / IEC 62682 and the control room's API, on both
engines: shelving (manual unshelve, expiry, one-shot), comments apart from acknowledging,
re-alarm by the wall clock, the paged and filtered journal with categories, the calibration
window, and the learned band with its admin actions and history."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from alarm_fixtures import healthy, iso, post
from core.clock import now_us, to_us
from service.alarms.engine import AlarmEngine
from service.db import make_engine

RULE = "seizure_torque_above_model"


def tick(db_url: str, wall_us: int) -> None:
    engine = make_engine(db_url)
    with Session(engine) as session, session.begin():
        AlarmEngine().tick(session, wall_us)
    engine.dispose()


def alarm(client: TestClient, headers: dict[str, str], fid: int, rule: str = RULE
          ) -> dict[str, Any]:
    found = [a for a in client.get("/v1/alarms", headers=headers,
                                   params={"include_normal": True, "feeder_id": fid}).json()
             if a["rule"] == rule]
    assert found, f"no alarm row for {rule}"
    result: dict[str, Any] = found[0]
    return result


def entries(client: TestClient, headers: dict[str, str], **params: Any) -> list[dict[str, Any]]:
    response = client.get("/v1/alarms/journal", headers=headers,
                          params={"start": iso(0), "end": iso(86400), **params})
    assert response.status_code == 200, response.text
    result: list[dict[str, Any]] = response.json()
    return result


def densify(client: TestClient, ingester: dict[str, str], fid: int, start_s: float) -> None:
    post(client, ingester, fid, healthy(start_s, start_s + 60, factor=2.0))


def recover(client: TestClient, ingester: dict[str, str], fid: int, start_s: float) -> None:
    post(client, ingester, fid, healthy(start_s, start_s + 40))


QUIET_STALE = {"rules": {f"dq_stale_{c}": {"limit": 86400}
                         for c in ("screw_torque_nm", "reactor_pressure_pa")}}
"""The readings here are hours old by the wall clock a tick is run at: staleness would
suppress the model rules (correctly); these tests are about shelving and re-alarm"""


@pytest.fixture
def raised(client: TestClient, admin: dict[str, str], ingester: dict[str, str],
           calibrated: dict[str, Any]) -> Iterator[int]:
    """A calibrated feeder whose torque-above-band alarm is active and unacknowledged."""
    fid = int(calibrated["id"])
    patched = client.patch(f"/v1/feeders/{fid}", headers=admin, json={"bands": QUIET_STALE})
    assert patched.status_code == 200, patched.text
    densify(client, ingester, fid, 600)
    yield fid


# ------------------------------------------------------------------------------ shelving


def test_manual_unshelve_returns_an_active_alarm_to_unacknowledged(
        client: TestClient, admin: dict[str, str], reader: dict[str, str],
        ingester: dict[str, str], raised: int) -> None:
    """ISA-18.2 / IEC 62682: leaving the shelf an alarm returns to normal and is re-evaluated
    there: still active, it annunciates again as a new, unacknowledged alarm."""
    body = {"reason": "known", "duration_s": 600}
    assert client.post(f"/v1/alarms/{raised}/{RULE}/shelve", headers=admin,
                       json=body).json()["state"] == "shelved"
    densify(client, ingester, raised, 660)  # still active while shelved
    before = now_us()
    back = client.post(f"/v1/alarms/{raised}/{RULE}/unshelve", headers=admin).json()
    assert (back["state"], back["active"]) == ("unacknowledged", True)
    assert to_us(datetime.fromisoformat(back["active_since"])) >= before  # a new alarm


def test_manual_unshelve_of_an_alarm_that_returned_to_normal_is_normal(
        client: TestClient, admin: dict[str, str], ingester: dict[str, str],
        raised: int) -> None:
    client.post(f"/v1/alarms/{raised}/{RULE}/shelve", headers=admin,
                json={"reason": "known", "duration_s": 600})
    recover(client, ingester, raised, 660)
    back = client.post(f"/v1/alarms/{raised}/{RULE}/unshelve", headers=admin).json()
    assert (back["state"], back["active"]) == ("normal", False)


@pytest.mark.parametrize(("still_active", "state"), [(True, "unacknowledged"),
                                                     (False, "normal")])
def test_a_shelve_expiry_does_what_a_manual_unshelve_does(
        client: TestClient, admin: dict[str, str], reader: dict[str, str],
        ingester: dict[str, str], raised: int, db_url: str, still_active: bool,
        state: str) -> None:
    shelved = client.post(f"/v1/alarms/{raised}/{RULE}/shelve", headers=admin,
                          json={"reason": "known", "duration_s": 60}).json()
    if not still_active:
        recover(client, ingester, raised, 660)
    until_us = to_us(datetime.fromisoformat(shelved["shelved_until"]))
    tick(db_url, until_us + 3_000_000)
    assert alarm(client, reader, raised)["state"] == state
    (expiry,) = [e for e in entries(client, reader, rule=RULE) if e["event"] == "unshelved"]
    assert (expiry["actor"], expiry["message"]) == ("engine", "shelve expired")
    assert to_us(datetime.fromisoformat(expiry["time"])) == until_us  # its cause's clock


def test_one_shot_shelving_clears_itself_when_the_alarm_returns_to_normal(
        client: TestClient, admin: dict[str, str], reader: dict[str, str],
        ingester: dict[str, str], raised: int) -> None:
    """OPC UA Part 9 OneShotShelve: shelved for the current activation; when the alarm
    returns to normal the shelve clears (in the readings' time) and the next activation
    annunciates."""
    one_shot = client.post(f"/v1/alarms/{raised}/{RULE}/shelve", headers=admin,
                           json={"reason": "riding it out", "one_shot": True})
    assert one_shot.status_code == 200, one_shot.text
    assert (one_shot.json()["state"], one_shot.json()["shelve_one_shot"]) == ("shelved", True)
    recover(client, ingester, raised, 660)
    cleared = alarm(client, reader, raised)
    assert (cleared["state"], cleared["shelve_one_shot"], cleared["shelved_until"]) == (
        "normal", False, None)
    journal = entries(client, reader, rule=RULE)
    hidden, unshelved = journal[-2], journal[-1]
    assert hidden["event"] == "condition_changed_hidden"
    assert (unshelved["event"], unshelved["actor"]) == ("unshelved", "engine")
    assert "one-shot" in unshelved["message"] and unshelved["time"] == hidden["time"]
    densify(client, ingester, raised, 700)
    assert alarm(client, reader, raised)["state"] == "unacknowledged"


def test_one_shot_on_an_inactive_alarm_holds_its_next_activation(
        client: TestClient, admin: dict[str, str], reader: dict[str, str],
        ingester: dict[str, str], calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    shelved = client.post(f"/v1/alarms/{fid}/{RULE}/shelve", headers=admin,
                          json={"reason": "start-up", "one_shot": True})
    assert shelved.json()["state"] == "shelved"
    densify(client, ingester, fid, 600)
    assert alarm(client, reader, fid)["state"] == "shelved"  # the activation is hidden
    recover(client, ingester, fid, 660)
    assert alarm(client, reader, fid)["state"] == "normal"


def test_a_timed_shelve_needs_its_duration(client: TestClient, admin: dict[str, str],
                                           raised: int) -> None:
    refused = client.post(f"/v1/alarms/{raised}/{RULE}/shelve", headers=admin,
                          json={"reason": "no end"})
    assert refused.status_code == 422
    assert refused.json()["detail"] == [{"field": "body.duration_s",
                                         "reason": "required unless one_shot is true"}]


# ------------------------------------------------------------------ comments, re-alarm


def test_comments_are_separate_from_acknowledging(client: TestClient, reader: dict[str, str],
                                                  operator: dict[str, str],
                                                  raised: int) -> None:
    before = alarm(client, reader, raised)
    assert client.post(f"/v1/alarms/{raised}/{RULE}/comments", headers=reader,
                       json={"text": "a dashboard"}).status_code == 403
    made = client.post(f"/v1/alarms/{raised}/{RULE}/comments", headers=operator,
                       json={"text": "checking the chute"})
    assert made.status_code == 201, made.text
    assert (made.json()["event"], made.json()["message"]) == ("comment", "checking the chute")
    assert made.json()["actor"].startswith("key:")
    after = alarm(client, reader, raised)
    assert (after["state"], after["message"]) == (before["state"], before["message"])
    acked = client.post(f"/v1/alarms/{raised}/{RULE}/acknowledge", headers=operator,
                        json={"comment": "feed reduced"}).json()
    assert (acked["state"], acked["message"]) == ("acknowledged", before["message"])
    notes = client.get(f"/v1/alarms/{raised}/{RULE}/comments", headers=reader).json()
    assert [n["message"] for n in notes] == ["checking the chute", "feed reduced"]
    assert client.post(f"/v1/alarms/{raised}/no_such_rule/comments", headers=operator,
                       json={"text": "x"}).status_code == 404
    assert client.post(f"/v1/alarms/{raised}/{RULE}/comments", headers=operator,
                       json={"text": ""}).status_code == 422


def test_re_alarm_is_judged_by_the_wall_clock_and_stamped_when_due(
        client: TestClient, reader: dict[str, str], operator: dict[str, str], raised: int,
        db_url: str) -> None:
    acked = client.post(f"/v1/alarms/{raised}/{RULE}/acknowledge", headers=operator).json()
    acked_us = to_us(datetime.fromisoformat(acked["acknowledged"]))
    re_alarm_us = 1800 * 1_000_000
    tick(db_url, acked_us + re_alarm_us - 1_000_000)
    assert alarm(client, reader, raised)["state"] == "acknowledged"
    tick(db_url, acked_us + re_alarm_us + 2_000_000)
    assert alarm(client, reader, raised)["state"] == "unacknowledged"
    (again,) = [e for e in entries(client, reader, rule=RULE) if e["event"] == "re_alarm"]
    assert to_us(datetime.fromisoformat(again["time"])) == acked_us + re_alarm_us


# ----------------------------------------------------------------------------- journal


def test_the_journal_pages_with_a_cursor(client: TestClient, reader: dict[str, str],
                                         ingester: dict[str, str], raised: int) -> None:
    recover(client, ingester, raised, 660)
    densify(client, ingester, raised, 700)
    whole = entries(client, reader)
    assert len(whole) >= 3
    pages, cursor = [], None
    while True:
        params: dict[str, Any] = {"start": iso(0), "limit": 2}
        if cursor:
            params["cursor"] = cursor
        page = client.get("/v1/alarms/journal", headers=reader, params=params)
        pages += page.json()
        cursor = page.headers.get("x-next-cursor")
        if cursor is None:
            assert "link" not in page.headers
            break
        assert len(page.json()) == 2 and 'rel="next"' in page.headers["link"]
        assert f"cursor={cursor}" in page.headers["link"]
    assert pages == whole
    bad = client.get("/v1/alarms/journal", headers=reader, params={"cursor": "x9"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "query.cursor"


def test_journal_and_alarm_filters_refuse_what_does_not_exist(
        client: TestClient, reader: dict[str, str], raised: int) -> None:
    for path in ("/v1/alarms/journal", "/v1/alarms"):
        unknown = client.get(path, headers=reader, params={"feeder_id": 999})
        assert unknown.status_code == 422
        assert unknown.json()["detail"] == [{"field": "query.feeder_id",
                                             "reason": "unknown feeder 999"}]
        bad = client.get(path, headers=reader, params={"priority": "urgent"})
        assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "query.priority"
    rule = client.get("/v1/alarms/journal", headers=reader,
                      params={"rule": "seizure_torque_above_modle"})
    assert rule.status_code == 422 and rule.json()["detail"][0]["field"] == "query.rule"
    assert rule.json()["detail"][0]["reason"].startswith("unknown rule")


def test_every_entry_carries_its_category(client: TestClient, reader: dict[str, str],
                                          ingester: dict[str, str], raised: int) -> None:
    post(client, ingester, raised, [(t, "screw_torque_nm", 250.0) for t in range(700, 740)]
         + [(t, "reactor_pressure_pa", 2.5e5 + t) for t in range(700, 740)])
    journal = entries(client, reader)
    categories = {e["rule"]: e["category"] for e in journal}
    assert categories[RULE] == "process"
    assert categories["dq_flatline_screw_torque_nm"] == "data_quality"
    only = entries(client, reader, category="data_quality")
    assert only and {e["category"] for e in only} == {"data_quality"}
    assert {a["category"] for a in client.get("/v1/alarms", headers=reader,
                                              params={"category": "process"}).json()} == {
        "process"}


def test_a_calibration_window_that_starts_after_it_ends_says_so(
        client: TestClient, admin: dict[str, str], feeder: dict[str, Any]) -> None:
    refused = client.post(f"/v1/feeders/{feeder['id']}/calibration", headers=admin,
                          json={"start": iso(600), "end": iso(0)})
    assert refused.status_code == 422
    (problem,) = refused.json()["detail"]
    assert problem["field"] == "body.start"
    assert problem["reason"].startswith("must be before body.end")
    assert "starts after it ends" in problem["reason"]


# -------------------------------------------------------------------------------- band


def test_the_band_with_how_it_was_learned_and_its_admin_actions(
        client: TestClient, admin: dict[str, str], reader: dict[str, str],
        ingester: dict[str, str], feeder: dict[str, Any], calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    recover(client, ingester, fid, 600)
    band = client.get(f"/v1/feeders/{fid}/band", headers=reader).json()
    assert band["mode"] == "provisional" and band["k"] == pytest.approx(
        calibrated["calibration"]["k"])
    assert band["lower_ratio"] < 1 < band["upper_ratio"] and band["samples"] == 0
    assert band["upper_torque_nm"] == pytest.approx(band["expected_torque_nm"]
                                                    * band["upper_ratio"])
    assert band["learn_time_s"] == 6 * 3600 and band["q_low_level"] == 0.05
    status = client.get(f"/v1/feeders/{fid}/status", headers=reader).json()
    assert status["band"] == band
    frozen = client.post(f"/v1/feeders/{fid}/band/freeze", headers=admin,
                         json={"reason": "commissioning"}).json()
    assert frozen["frozen"] is True
    assert client.post(f"/v1/feeders/{fid}/band/freeze", headers=reader).status_code == 403
    assert client.post(f"/v1/feeders/{fid}/band/melt", headers=admin).status_code == 422
    assert client.post(f"/v1/feeders/{fid}/band/unfreeze", headers=admin).json()["frozen"] \
        is False
    override = client.put(f"/v1/feeders/{fid}/band/override", headers=admin, json={
        "lower_ratio": 0.8, "upper_ratio": 1.3, "reason": "vendor limits"}).json()
    assert (override["mode"], override["lower_ratio"], override["upper_ratio"]) == (
        "override", 0.8, 1.3)
    post(client, ingester, fid, healthy(640, 680, factor=1.4))  # above the override's 1.3
    assert alarm(client, reader, fid)["state"] == "unacknowledged"
    bad = client.put(f"/v1/feeders/{fid}/band/override", headers=admin, json={
        "lower_ratio": 1.2, "upper_ratio": 1.3, "reason": "x"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "body.lower_ratio"
    reset = client.post(f"/v1/feeders/{fid}/band/reset", headers=admin).json()
    assert (reset["mode"], reset["frozen"], reset["override"]) == ("provisional", False, None)
    history = client.get(f"/v1/feeders/{fid}/band/history", headers=reader,
                         params={"start": iso(0), "end": iso(7200)}).json()
    notes = [(h["mode"], h["actor"].split(":")[0], h["note"].split(":")[0]) for h in history]
    assert notes[0][:2] == ("provisional", "engine")  # the calibration's band
    assert [n[2] for n in notes[1:]] == ["freeze", "unfreeze", "override 0.8 … 1.3", "reset"]
    assert all(datetime.fromisoformat(h["time"]) <= datetime.fromisoformat(iso(680))
               + timedelta(seconds=1) for h in history)


def test_no_band_before_a_calibration(client: TestClient, reader: dict[str, str],
                                      admin: dict[str, str], feeder: dict[str, Any]) -> None:
    answer = client.get(f"/v1/feeders/{feeder['id']}/band", headers=reader)
    assert answer.status_code == 409 and "no calibration yet" in answer.json()["detail"]
    status = client.get(f"/v1/feeders/{feeder['id']}/status", headers=reader).json()
    assert status["band"] is None and "no calibration yet" in status["band_unavailable"]
    assert client.post(f"/v1/feeders/{feeder['id']}/band/reset",
                       headers=admin).status_code == 409
