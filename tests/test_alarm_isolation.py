"""No alarm failure costs a reading, on both engines: a rule made to raise leaves the batch
stored and acknowledged, logs the feeder and the rule, and raises dq_alarms_not_evaluated;
first batches for new feeders arriving together all succeed (race-free rule state)."""

from __future__ import annotations

import logging
import threading
from dataclasses import replace
from datetime import timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from alarm_fixtures import T0, healthy, iso, post
from core.reading import Reading
from service.alarms.engine import AlarmEngine
from service.alarms.evaluator import Evaluator
from service.alarms.rules import (
    DEFAULT_RULES,
    RULES,
    UNJUDGED,
    FeederContext,
    Judgement,
    Rule,
    RuleConfig,
    RuleSet,
)
from service.api.app import create_app
from service.db import make_engine
from service.runtime import build_runtime
from service.settings import Settings
from service.tables import AlarmRow, FeederRow, ReadingRow, RuleStateRow


def stored(db_url: str, feeder_id: int) -> int:
    engine = make_engine(db_url)
    with Session(engine) as session:
        count = session.scalar(select(func.count()).select_from(ReadingRow).where(
            ReadingRow.feeder_id == feeder_id))
    engine.dispose()
    return int(count or 0)


def raising_rules() -> RuleSet:
    """The shipped rules and one whose judge raises once torque exceeds 1,000 N·m."""
    def judge(s: Evaluator, ctx: FeederContext, config: RuleConfig) -> Judgement:
        torque = s.value("screw_torque_nm")
        if torque is not None and torque > config.limit:
            raise ZeroDivisionError("made to raise")
        return UNJUDGED

    broken = Rule("seizure_broken", "Broken on purpose", replace(
        DEFAULT_RULES["seizure_torque_high"], limit=1000.0), "screw torque [N·m]", "process",
        "seizure", judge, ("screw_torque_nm",))
    return RuleSet((*RULES, broken))


def test_a_rule_that_raises_costs_no_reading(client: TestClient, reader: dict[str, str],
                                              ingester: dict[str, str], feeder: dict[str, Any],
                                              settings: Settings, db_url: str,
                                              caplog: pytest.LogCaptureFixture) -> None:
    """The real app and pipeline, with an engine whose rules include one made to raise: the
    batch is stored and acknowledged all the same, the log names the feeder and the rule, and
    the feeder's alarms say they are not evaluated, until an evaluation succeeds again."""
    runtime = build_runtime(settings, alarms=False)
    runtime.pipeline.hooks.append(AlarmEngine(ruleset=raising_rules()))
    fid = feeder["id"]
    with TestClient(create_app(runtime)) as broken:
        post(broken, ingester, fid, healthy(0, 20))  # 76 N·m: judged, does not raise
        rows = healthy(20, 40, factor=15.0)  # 1,140 N·m: the rule raises
        with caplog.at_level(logging.ERROR, logger="plugwatch.alarms"):
            answer = broken.post("/v1/readings", headers=ingester, json={"readings": [
                {"feeder_id": fid, "time": iso(t), "channel": c, "value": v}
                for t, c, v in rows]})
        assert answer.status_code == 200, answer.text
        assert answer.json()["stored"] == len(rows) and stored(db_url, fid) == 3 * 40
        post(broken, ingester, fid, healthy(40, 60, factor=15.0))  # still failing
    runtime.close()
    logged = [r.getMessage() for r in caplog.records if r.name == "plugwatch.alarms"]
    assert logged and f"feeder {fid}" in logged[0] and "rule seizure_broken" in logged[0]
    (alarm,) = client.get("/v1/alarms", headers=reader).json()
    assert (alarm["rule"], alarm["state"], alarm["category"]) == (
        "dq_alarms_not_evaluated", "unacknowledged", "system")
    assert "not being evaluated" in alarm["message"]
    assert "rule seizure_broken" in alarm["message"]
    events = [j["event"] for j in client.get("/v1/alarms/journal", headers=reader, params={
        "rule": "dq_alarms_not_evaluated", "start": iso(0)}).json()]
    assert events == ["activated"]  # raised once, not per batch
    post(client, ingester, fid, healthy(60, 80, factor=20.0))  # the shipped rules: judged
    alarms = {a["rule"]: a["state"] for a in client.get("/v1/alarms", headers=reader).json()}
    assert alarms["dq_alarms_not_evaluated"] == "rtn_unacknowledged"
    assert alarms["seizure_torque_high"] == "unacknowledged"
    assert stored(db_url, fid) == 3 * 80


def test_bands_an_older_version_stored_unchecked_are_ignored_not_fatal(
        client: TestClient, reader: dict[str, str], ingester: dict[str, str],
        feeder: dict[str, Any], db_url: str, caplog: pytest.LogCaptureFixture) -> None:
    """``"0.8"`` as the torque-high limit, stored before the API checked ``bands``: the value
    is ignored with a warning naming its path; readings, status and band all answer."""
    fid = feeder["id"]
    engine = make_engine(db_url)
    with Session(engine) as session:
        row = session.get(FeederRow, fid)
        assert row is not None
        row.bands = {"rules": {"seizure_torque_high": {"limit": "0.8"}, "nope": 1}}
        session.commit()
    engine.dispose()
    with caplog.at_level(logging.WARNING, logger="plugwatch.alarms"):
        post(client, ingester, fid, healthy(0, 20, factor=20.0))
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert "bands.rules.seizure_torque_high.limit: stored value '0.8' ignored" in warned
    alarm = next(a for a in client.get("/v1/alarms", headers=reader).json()
                 if a["rule"] == "seizure_torque_high")
    assert alarm["limit"] == pytest.approx(0.8 * feeder["rated_screw_torque_nm"])  # default
    assert client.get(f"/v1/feeders/{fid}/status", headers=reader).status_code == 200


def test_first_batches_for_new_feeders_arriving_together_all_succeed(
        client: TestClient, admin: dict[str, str], feeder: dict[str, Any], settings: Settings,
        db_url: str, caplog: pytest.LogCaptureFixture) -> None:
    """Four writers each post the first batch of each of five new feeders at the same moment:
    the rule state is created once per feeder (insert-if-absent, then lock); no batch fails,
    and no evaluation either (the isolation would keep the readings, but log the failure and
    raise dq_alarms_not_evaluated)."""
    body = {k: feeder[k] for k in ("geometry", "drive", "feedstock_id")}
    feeders = [client.post("/v1/feeders", headers=admin,
                           json={**body, "name": f"new {i}"}).json()["id"] for i in range(5)]
    runtime = build_runtime(settings)
    writers = 4
    start = threading.Barrier(writers * len(feeders))
    errors: list[BaseException] = []

    def first_batch(fid: int, writer: int) -> None:
        readings = [Reading(fid, T0 + timedelta(seconds=writer * 100 + s), channel, value,
                            "http")
                    for s in range(50) for channel, value in (
                        ("screw_torque_nm", 101.0 + s % 3), ("reactor_pressure_pa", 2.5e5))]
        start.wait()
        try:
            runtime.pipeline.ingest(readings)
        except BaseException as error:  # the failure itself is the finding
            errors.append(error)

    threads = [threading.Thread(target=first_batch, args=(fid, w))
               for fid in feeders for w in range(writers)]
    with caplog.at_level(logging.ERROR, logger="plugwatch.alarms"):
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(60)
    runtime.close()
    assert errors == []
    assert [r.getMessage() for r in caplog.records if r.name == "plugwatch.alarms"] == []
    engine = make_engine(db_url)
    with Session(engine) as session:
        states = session.scalars(select(RuleStateRow.feeder_id).where(
            RuleStateRow.feeder_id.in_(feeders))).all()
        failed = session.scalars(select(AlarmRow.feeder_id).where(
            AlarmRow.rule == "dq_alarms_not_evaluated")).all()
    engine.dispose()
    assert failed == []
    assert sorted(states) == sorted(feeders)
    assert all(stored(db_url, fid) == writers * 100 for fid in feeders)
