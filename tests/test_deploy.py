"""deploy/: the Grafana dashboard asks only for metrics /metrics exposes, the Prometheus scrape
config authenticates as /metrics requires, and docker-compose.yml runs both as an optional
profile."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import yaml
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

ROOT = Path(__file__).resolve().parents[1]
DASHBOARD = ROOT / "deploy" / "grafana" / "dashboards" / "plugwatch.json"


def exposed_names(text: str) -> set[str]:
    names: set[str] = set()
    for family in text_string_to_metric_families(text):
        names.add(family.name)
        names |= {s.name for s in family.samples}
        suffixes = {"counter": ("_total",), "histogram": ("_bucket", "_count", "_sum")}
        names |= {family.name + s for s in suffixes.get(family.type, ())}
    return names


def expressions(dashboard: dict[str, Any]) -> list[str]:
    found = [t["expr"] for p in dashboard["panels"] for t in p.get("targets", [])]
    found += [v["definition"] for v in dashboard["templating"]["list"]]
    return found


def test_dashboard_queries_only_exposed_metrics(client: TestClient, reader: dict[str, str],
                                                feeder: dict[str, Any]) -> None:
    dashboard = json.loads(DASHBOARD.read_text())
    exposed = exposed_names(client.get("/metrics", headers=reader).text)
    asked = {name for expr in expressions(dashboard)
             for name in re.findall(r"\bplugwatch_[a-z_]+", expr)}
    assert len(asked) >= 20
    assert asked <= exposed, sorted(asked - exposed)
    sources = {p["datasource"]["uid"] for p in dashboard["panels"]}
    datasources = yaml.safe_load((ROOT / "deploy/grafana/provisioning/datasources/"
                                  "prometheus.yml").read_text())["datasources"]
    assert sources == {d["uid"] for d in datasources}


def test_scrape_config_and_compose_profile() -> None:
    config = yaml.safe_load((ROOT / "deploy/prometheus/prometheus.yml").read_text())
    (job,) = config["scrape_configs"]
    assert job["metrics_path"] == "/metrics"
    assert job["authorization"]["type"] == "Bearer"
    assert job["static_configs"][0]["targets"] == ["plugwatch:8000"]
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    services = compose["services"]
    for name in ("prometheus", "grafana"):
        assert services[name]["profiles"] == ["monitoring"]
    assert "profiles" not in services["plugwatch"] and "profiles" not in services["db"]
    mounts = " ".join(services["prometheus"]["volumes"] + services["grafana"]["volumes"])
    for path in ("./deploy/prometheus/prometheus.yml", "./deploy/grafana/dashboards",
                 "./deploy/grafana/provisioning"):
        assert path in mounts and (ROOT / path).exists()
    secret = Path(job["authorization"]["credentials_file"]).name
    assert "./deploy/prometheus/secrets:/etc/prometheus/secrets" in mounts
    assert (ROOT / "deploy/prometheus/secrets/.gitignore").read_text().startswith("*")
    assert secret == "plugwatch-read.key"
