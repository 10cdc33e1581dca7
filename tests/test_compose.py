"""The deployment files: docker-compose.yml and Dockerfile, checked by parsing (no Docker engine).

The compose file must run PostgreSQL with a health check, start PlugWatch only once the database
is healthy, apply the migrations before serving, ship no default secret and keep both data
directories in named volumes. The Dockerfile must build a non-root python 3.11 image with a
health check on ``/healthz``.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
COMPOSE_FILE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
README = ROOT / "README.md"

UPGRADE = ("plugwatch", "db", "upgrade")
SERVE = ("plugwatch", "serve")


# --- helpers -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    data = yaml.safe_load(COMPOSE_FILE.read_text(encoding="utf-8"))
    assert isinstance(data, dict), "docker-compose.yml must be a mapping"
    return data


def _service(compose: dict[str, Any], name: str) -> dict[str, Any]:
    services = compose.get("services")
    assert isinstance(services, dict), "docker-compose.yml has no services mapping"
    service = services.get(name)
    assert isinstance(service, dict), f"docker-compose.yml has no service {name!r}"
    return service


def _environment(service: dict[str, Any]) -> dict[str, str]:
    """A service's environment as a mapping, whether written as a mapping or a list."""
    env = service.get("environment", {})
    if isinstance(env, list):
        pairs = (str(item).split("=", 1) for item in env)
        return {p[0]: (p[1] if len(p) == 2 else "") for p in pairs}
    assert isinstance(env, dict), "environment must be a mapping or a list"
    return {str(k): "" if v is None else str(v) for k, v in env.items()}


def _words(command: Any) -> list[str]:
    """A compose ``command`` / ``test`` or a Dockerfile exec form as a list of words."""
    if isinstance(command, str):
        return shlex.split(command)
    assert isinstance(command, list), f"command must be a string or a list, got {command!r}"
    return [str(word) for word in command]


def _shell_steps(words: list[str]) -> list[list[str]]:
    """The simple commands of a command line, unwrapping ``sh -c '...'``, split at && ; |."""
    if len(words) >= 3 and words[0] in ("sh", "/bin/sh", "bash", "/bin/bash") and "-c" in words:
        script = words[words.index("-c") + 1]
        lexer = shlex.shlex(script, posix=True, punctuation_chars=True)
        lexer.whitespace_split = True
        words = list(lexer)
    steps: list[list[str]] = [[]]
    for word in words:
        if word in ("&&", ";", "||", "|", "&"):
            steps.append([])
        else:
            steps[-1].append(word)
    return [step for step in steps if step]


def _index_of(steps: list[list[str]], prefix: tuple[str, ...]) -> int:
    for i, step in enumerate(steps):
        if tuple(step[: len(prefix)]) == prefix:
            return i
    return -1


def _assert_upgrade_then_serve(words: list[str], where: str) -> None:
    steps = _shell_steps(words)
    upgrade, serve = _index_of(steps, UPGRADE), _index_of(steps, SERVE)
    assert upgrade >= 0, f"{where}: no `plugwatch db upgrade` in {words!r}"
    assert serve >= 0, f"{where}: no `plugwatch serve` in {words!r}"
    assert upgrade < serve, f"{where}: `plugwatch db upgrade` must run before `plugwatch serve`"
    joined = " ".join(words)
    between = joined[joined.index("upgrade") : joined.index("serve")]
    assert "&&" in between, f"{where}: serve must only start if the upgrade succeeded (use &&)"
    serve_step = steps[serve]
    assert "--host" in serve_step and serve_step[serve_step.index("--host") + 1] == "0.0.0.0", (
        f"{where}: serve must listen on 0.0.0.0 inside the container"
    )
    assert "--port" in serve_step and serve_step[serve_step.index("--port") + 1] == "8000", (
        f"{where}: serve must listen on port 8000"
    )


def _named_volume_source(mount: Any) -> str | None:
    """The source of a service volume entry if it is a named volume (not a bind mount)."""
    if isinstance(mount, dict):
        if mount.get("type", "volume") != "volume":
            return None
        source = mount.get("source")
        target = mount.get("target")
        return f"{source}:{target}" if source else None
    text = str(mount)
    source = text.split(":", 1)[0]
    if ":" not in text or source.startswith((".", "/", "~", "$")):
        return None
    return text


def _named_volumes(service: dict[str, Any]) -> dict[str, str]:
    """Target directory -> named volume, for the service's named-volume mounts."""
    result: dict[str, str] = {}
    for mount in service.get("volumes", []):
        spec = _named_volume_source(mount)
        if spec is not None:
            name, target = spec.split(":")[:2]
            result[target] = name
    return result


# --- docker-compose.yml --------------------------------------------------------------------------


def test_compose_has_no_obsolete_version_key(compose: dict[str, Any]) -> None:
    assert "version" not in compose, "the compose spec has no `version:` key"
    assert set(_service(compose, "db")) and set(_service(compose, "plugwatch"))


def test_db_is_official_postgres_image(compose: dict[str, Any]) -> None:
    image = str(_service(compose, "db").get("image", ""))
    assert re.fullmatch(r"(docker\.io/)?(library/)?postgres:[0-9][\w.-]*", image), (
        f"db must use an official, version-pinned postgres image, got {image!r}"
    )


def test_db_healthcheck_uses_pg_isready(compose: dict[str, Any]) -> None:
    db = _service(compose, "db")
    healthcheck = db.get("healthcheck")
    assert isinstance(healthcheck, dict), "db needs a healthcheck"
    test = _words(healthcheck.get("test"))
    assert test and test[0] in ("CMD", "CMD-SHELL"), f"healthcheck test must be CMD form: {test}"
    words = test[1:] if test[0] == "CMD" else shlex.split(" ".join(test[1:]))
    assert words and words[0] == "pg_isready", f"healthcheck must run pg_isready, got {words}"
    env = _environment(db)
    assert words[words.index("-U") + 1] == env["POSTGRES_USER"], "pg_isready must check its user"
    assert words[words.index("-d") + 1] == env["POSTGRES_DB"], "pg_isready must check its db"
    assert str(healthcheck.get("retries", "")).isdigit(), "healthcheck needs a retry count"


def test_db_credentials_and_data(compose: dict[str, Any]) -> None:
    db = _service(compose, "db")
    env = _environment(db)
    assert env.get("POSTGRES_USER") == "plugwatch"
    assert env.get("POSTGRES_DB") == "plugwatch"
    assert env.get("POSTGRES_PASSWORD", "").startswith("${POSTGRES_PASSWORD"), (
        "the db password must come from the environment"
    )
    assert _named_volumes(db).get("/var/lib/postgresql/data") == "pgdata"


def test_plugwatch_waits_for_healthy_db(compose: dict[str, Any]) -> None:
    depends_on = _service(compose, "plugwatch").get("depends_on")
    assert isinstance(depends_on, dict), "depends_on must be the long form with a condition"
    assert isinstance(depends_on.get("db"), dict), "plugwatch must depend on db"
    assert depends_on["db"].get("condition") == "service_healthy"


def test_plugwatch_is_built_from_this_repo(compose: dict[str, Any]) -> None:
    build = _service(compose, "plugwatch").get("build")
    context = build.get("context") if isinstance(build, dict) else build
    assert context in (".", "./"), f"plugwatch must be built from the repository root: {build!r}"


def test_plugwatch_database_url_points_at_db_service(compose: dict[str, Any]) -> None:
    url = _environment(_service(compose, "plugwatch")).get("PLUGWATCH_DATABASE_URL", "")
    assert url.startswith("postgresql+psycopg://"), f"need a psycopg (v3) URL, got {url!r}"
    parts = urlsplit(url)
    assert parts.hostname == "db", f"the database host must be the db service, got {parts!r}"
    assert parts.port in (None, 5432)
    db_env = _environment(_service(compose, "db"))
    assert parts.username == db_env["POSTGRES_USER"]
    assert parts.path.lstrip("/") == db_env["POSTGRES_DB"]
    assert parts.password == db_env["POSTGRES_PASSWORD"], "URL and db must share the password"


def test_plugwatch_runs_in_production_mode(compose: dict[str, Any]) -> None:
    env = _environment(_service(compose, "plugwatch"))
    assert env.get("PLUGWATCH_MODE") == "production"
    assert env.get("PLUGWATCH_DATA_DIR") == "/data"


def test_secret_key_is_required_from_environment(compose: dict[str, Any]) -> None:
    secret = _environment(_service(compose, "plugwatch")).get("PLUGWATCH_SECRET_KEY", "")
    assert re.fullmatch(r"\$\{PLUGWATCH_SECRET_KEY:\?[^}]*\}", secret), (
        "PLUGWATCH_SECRET_KEY must be ${PLUGWATCH_SECRET_KEY:?...}: required, no default secret; "
        f"got {secret!r}"
    )
    assert "PLUGWATCH_SECRET_KEY" not in str(_service(compose, "db")), "db needs no app secret"


def test_plugwatch_upgrades_db_before_serving(compose: dict[str, Any]) -> None:
    command = _service(compose, "plugwatch").get("command")
    _assert_upgrade_then_serve(_words(command), "docker-compose.yml plugwatch.command")


def test_plugwatch_publishes_port_8000(compose: dict[str, Any]) -> None:
    ports = [str(p) for p in _service(compose, "plugwatch").get("ports", [])]
    assert "8000:8000" in ports, f"plugwatch must publish 8000:8000, got {ports}"
    assert _service(compose, "plugwatch").get("restart") == "unless-stopped"


def test_data_directories_are_declared_named_volumes(compose: dict[str, Any]) -> None:
    declared = compose.get("volumes")
    assert isinstance(declared, dict), "top-level volumes must be declared"
    mounts = {
        "db": ("/var/lib/postgresql/data", "pgdata"),
        "plugwatch": ("/data", "plugwatch-data"),
    }
    for service_name, (target, expected) in mounts.items():
        named = _named_volumes(_service(compose, service_name))
        assert named.get(target) == expected, (
            f"{service_name}:{target} must be the named volume {expected!r}, got {named}"
        )
        assert expected in declared, f"volume {expected!r} is not declared at top level"
    for service_name in ("db", "plugwatch"):
        for name in _named_volumes(_service(compose, service_name)).values():
            assert name in declared, f"{service_name} uses undeclared volume {name!r}"


def test_every_plugwatch_setting_in_compose_is_in_readme() -> None:
    names = sorted(set(re.findall(r"\bPLUGWATCH_[A-Z0-9_]+\b", COMPOSE_FILE.read_text())))
    assert names, "docker-compose.yml names no PLUGWATCH_* setting"
    readme = README.read_text(encoding="utf-8")
    missing = [name for name in names if not re.search(rf"\b{name}\b", readme)]
    assert not missing, (
        f"README.md does not document these settings used in docker-compose.yml: {missing} "
        "(add them to the README's settings table)"
    )


# --- Dockerfile ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dockerfile() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) pairs, with continuation lines joined and comments dropped."""
    logical: list[str] = []
    pending = ""
    for raw in DOCKERFILE.read_text(encoding="utf-8").splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1].rstrip() + " "
            continue
        logical.append(pending + line)
        pending = ""
    if pending:
        logical.append(pending)
    instructions = []
    for line in logical:
        keyword, _, args = line.partition(" ")
        instructions.append((keyword.upper(), args.strip()))
    assert instructions, "Dockerfile is empty"
    return instructions


def _args(dockerfile: list[tuple[str, str]], keyword: str) -> list[str]:
    return [args for kw, args in dockerfile if kw == keyword]


def _exec_or_shell(args: str) -> list[str]:
    """A Dockerfile CMD/ENTRYPOINT argument: exec form (JSON) or shell form (``sh -c``)."""
    if args.startswith("["):
        words = yaml.safe_load(args)  # a JSON array is YAML too
        assert isinstance(words, list)
        return [str(w) for w in words]
    return ["sh", "-c", args]


def test_dockerfile_base_is_python_311(dockerfile: list[tuple[str, str]]) -> None:
    froms = _args(dockerfile, "FROM")
    assert froms, "Dockerfile has no FROM"
    image = froms[-1].split()[0]
    assert re.fullmatch(r"(docker\.io/)?(library/)?python:3\.11([.\d]*)(-[\w.-]+)?", image), (
        f"the final stage must be a python 3.11 image, got {image!r}"
    )


def test_dockerfile_runs_as_non_root(dockerfile: list[tuple[str, str]]) -> None:
    users = _args(dockerfile, "USER")
    assert users, "Dockerfile sets no USER: the service would run as root"
    final = users[-1].split(":")[0]
    assert final not in ("root", "0"), f"the final USER must not be root, got {users[-1]!r}"
    keywords = [kw for kw, _ in dockerfile]
    last_user = len(keywords) - 1 - keywords[::-1].index("USER")
    assert "CMD" in keywords[last_user:], "USER must be set before the CMD"


def test_dockerfile_installs_the_project(dockerfile: list[tuple[str, str]]) -> None:
    runs = " ".join(_args(dockerfile, "RUN"))
    assert re.search(r"pip install --no-cache-dir \.(\s|$)", runs), "must `pip install` the repo"


def test_dockerfile_healthcheck_hits_healthz(dockerfile: list[tuple[str, str]]) -> None:
    checks = _args(dockerfile, "HEALTHCHECK")
    assert len(checks) == 1, f"Dockerfile needs exactly one HEALTHCHECK, got {checks}"
    check = checks[0]
    assert " CMD " in f" {check} ", "HEALTHCHECK must run a command (not NONE)"
    assert "http://127.0.0.1:8000/healthz" in check, "HEALTHCHECK must request /healthz on 8000"
    assert "urllib" in check, "HEALTHCHECK must use python's urllib (no curl in the slim image)"


def test_dockerfile_exposes_8000_and_data_volume(dockerfile: list[tuple[str, str]]) -> None:
    exposed = " ".join(_args(dockerfile, "EXPOSE")).split()
    assert "8000" in exposed or "8000/tcp" in exposed, f"must EXPOSE 8000, got {exposed}"
    assert any("/data" in v for v in _args(dockerfile, "VOLUME")), "must declare VOLUME /data"
    env = " ".join(_args(dockerfile, "ENV"))
    assert re.search(r"PLUGWATCH_DATA_DIR[= ]/data\b", env), "must set PLUGWATCH_DATA_DIR=/data"


def test_dockerfile_cmd_upgrades_then_serves(dockerfile: list[tuple[str, str]]) -> None:
    cmds = _args(dockerfile, "CMD")
    assert cmds, "Dockerfile has no CMD"
    assert not _args(dockerfile, "ENTRYPOINT"), "an ENTRYPOINT would change how CMD runs"
    _assert_upgrade_then_serve(_exec_or_shell(cmds[-1]), "Dockerfile CMD")
