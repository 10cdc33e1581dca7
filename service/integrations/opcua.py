"""An OPC UA server (asyncua) for the plant's SCADA and historian.

Address space, per feeder, modelled on the OPC UA companion specifications for extrusion drives
(a drive quantity is an object with its actual value, its set / expected value and its
tolerance band, each an analog variable with engineering units):

    Objects/PlugWatch/Feeders/<feeder name>          ns=<urn:plugwatch>;s=feeder/<id>
        Torque            ActualValue, ExpectedValue, LowerTolerance, UpperTolerance [N·m],
                          LoadRatio, ExpectedRatio, SeizureMargin [-]
        Speed             ActualValue, RatedValue, LowerTolerance, UpperTolerance [rad/s]
        PlugPressure      Inferred, Predicted, Measured, Maximum [Pa]
        ReactorPressure   ActualValue [Pa]
        Calibration       K, Spread [-]
        Alarms/<rule>     the condition: State, Active, Acked, Shelved, Priority, Severity

Alarms & Conditions: every alarm journal entry the engine (or an operator) writes becomes an
``AlarmConditionType`` event from the feeder (ActiveState, AckedState, SuppressedOrShelved,
Severity from the priority, ConditionName = the rule, ConditionId = ``Alarms/<rule>``).
The standard ``Acknowledge`` method (i=9111) on a condition is the REST API's acknowledge: the
same domain call, the same journal entry, the same actor (``key:<name>#<id>``).

Users: user name and password; the password is a PlugWatch API key (``service.auth``). A key
with the ``read`` scope browses, reads and subscribes; acknowledging needs :data:`ACK_SCOPE`, as
the REST route does. Anonymous sessions are refused.
"""

from __future__ import annotations

import asyncio
import contextvars
import copy
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from asyncua import Node, Server, ua
from asyncua.crypto.permission_rules import SimpleRoleRuleset, User, UserRole
from asyncua.server.user_managers import UserManager

from core.clock import from_us
from service.alarms import actions, lifecycle
from service.alarms.rules import DEFAULT_RULES, RUNNING_FRACTION
from service.auth import SCOPES, Unauthenticated, authenticate
from service.errors import ConflictError, NotFoundError
from service.integrations.live import AlarmState, FeederLive
from service.integrations.runner import LiveFeed, pause
from service.runtime import Runtime
from service.tables import JournalRow

log = logging.getLogger("plugwatch.integrations.opcua")

NAMESPACE = "urn:plugwatch:feeders"
ACK_SCOPE = "operate"
"""The scope the REST acknowledge route asks for (``ReadActor`` in service/api/alarm_routes.py)"""
SEVERITY = {"low": 200, "medium": 400, "high": 700, "critical": 900}
"""ISA-18.2 priority → OPC UA severity (1 … 1000)"""

_UNECE = {"N·m": ("NU", "newton metre"), "Pa": ("PAL", "pascal"),
          "rad/s": ("2A", "radian per second"), "-": ("C62", "one")}


def eu_information(unit: str) -> ua.EUInformation:
    """Engineering units as OPC UA Part 8 has them: the UNECE common code packed into UnitId."""
    code, name = _UNECE[unit]
    unit_id = 0
    for char in code:
        unit_id = (unit_id << 8) | ord(char)
    return ua.EUInformation(NamespaceUri="http://www.opcfoundation.org/UA/units/un/cefact",
                            UnitId=unit_id, DisplayName=ua.LocalizedText(unit),
                            Description=ua.LocalizedText(name))


Getter = Callable[[FeederLive], tuple[float | None, datetime | None]]


def _at(channel: str) -> Getter:
    def get(f: FeederLive) -> tuple[float | None, datetime | None]:
        point = f.channels.get(channel)
        return (point.value, from_us(point.ts_us)) if point else (None, None)

    return get


def _of(attribute: str) -> Getter:
    return lambda f: (getattr(f, attribute), None)


VARIABLES: dict[str, tuple[tuple[str, str, Getter], ...]] = {
    "Torque": (("ActualValue", "N·m", _at("screw_torque_nm")),
               ("ExpectedValue", "N·m", _of("expected_torque_nm")),
               ("LowerTolerance", "N·m", _of("band_low_nm")),
               ("UpperTolerance", "N·m", _of("band_high_nm")),
               ("LoadRatio", "-", _of("load_ratio")),
               ("ExpectedRatio", "-", _of("torque_ratio")),
               ("SeizureMargin", "-", _of("seizure_margin"))),
    "Speed": (("ActualValue", "rad/s", _at("screw_speed_rad_s")),
              ("RatedValue", "rad/s", _of("rated_speed_rad_s")),
              ("LowerTolerance", "rad/s",
               lambda f: (RUNNING_FRACTION * f.rated_speed_rad_s, None)),
              ("UpperTolerance", "rad/s", _of("rated_speed_rad_s"))),
    "PlugPressure": (("Inferred", "Pa", _of("inferred_plug_pressure_pa")),
                     ("Predicted", "Pa", _of("predicted_plug_pressure_pa")),
                     ("Measured", "Pa", _at("plug_pressure_pa")),
                     ("Maximum", "Pa", _of("max_plug_pressure_pa"))),
    "ReactorPressure": (("ActualValue", "Pa", _at("reactor_pressure_pa")),),
    "Calibration": (("K", "-", _of("calibration_k")), ("Spread", "-", _of("calibration_spread"))),
}
"""Object → its variables: (browse name, unit, how to get the value from the live state)"""
CONDITION_VARIABLES = ("State", "Active", "Acked", "Shelved", "Priority", "Severity")


# ----------------------------------------------------------------------------- users

@dataclass
class KeyUser(User):  # type: ignore[misc]
    """An OPC UA session's user: the API key it logged in with."""

    actor: str = ""
    scopes: frozenset[str] = frozenset()


_caller: contextvars.ContextVar[KeyUser | None] = contextvars.ContextVar("opcua_caller",
                                                                        default=None)


class KeyUsers(UserManager):  # type: ignore[misc]
    """User name and password → a PlugWatch API key with the ``read`` scope (the user name is
    free text; the password is the key)."""

    def __init__(self, runtime: Runtime) -> None:
        self.runtime = runtime

    def get_user(self, iserver: Any, username: str | None = None,
                 password: str | None = None, certificate: Any = None) -> User | None:
        if not password:
            return None
        try:
            with self.runtime.sessions() as session:
                key = authenticate(session, password, self.runtime.settings.secret_key)
        except Unauthenticated:
            return None
        if not key.grants("read"):
            return None
        granted = frozenset(s for s in SCOPES if key.grants(s))
        return KeyUser(role=UserRole.User, name=key.name, actor=key.actor, scopes=granted)


class CallerRules(SimpleRoleRuleset):  # type: ignore[misc]
    """asyncua's role rules, remembering who sends each request for the method callbacks (a
    request is checked and then served in the same task, so a context variable carries it)."""

    def check_validity(self, user: User, action_type_id: ua.NodeId, body: Any) -> bool:
        _caller.set(user if isinstance(user, KeyUser) else None)
        allowed: bool = super().check_validity(user, action_type_id, body)
        return allowed


# ------------------------------------------------------------------------- the space

@dataclass
class FeederNodes:
    node: Node
    values: dict[tuple[str, str], Node]
    conditions: dict[str, dict[str, Node]]
    condition_ids: dict[str, ua.NodeId]
    last: dict[Any, Any] = field(default_factory=dict)


@dataclass
class PlugWatchSpace:
    """The address space, kept in step with the live state and the journal."""

    runtime: Runtime
    server: Server
    idx: int
    feeders_folder: Node
    feeders: dict[int, FeederNodes] = field(default_factory=dict)
    by_condition: dict[ua.NodeId, tuple[int, str]] = field(default_factory=dict)
    last_event: dict[tuple[int, str], bytes] = field(default_factory=dict)
    events: Any = None
    """asyncua's generator of AlarmConditionType events from the Server object"""
    event_template: Any = None

    def nid(self, path: str) -> ua.NodeId:
        return ua.NodeId(path, self.idx)

    async def add_feeder(self, f: FeederLive) -> FeederNodes:
        base = f"feeder/{f.feeder_id}"
        node = await self.feeders_folder.add_object(self.nid(base), ua.QualifiedName(f.name,
                                                                                   self.idx))
        await node.add_property(self.nid(f"{base}/FeederId"), ua.QualifiedName("FeederId",
                                                                               self.idx),
                                f.feeder_id, ua.VariantType.UInt32)
        await node.set_event_notifier([ua.EventNotifier.SubscribeToEvents])
        values: dict[tuple[str, str], Node] = {}
        for group, variables in VARIABLES.items():
            obj = await node.add_object(self.nid(f"{base}/{group}"),
                                        ua.QualifiedName(group, self.idx))
            for name, unit, _ in variables:
                var = await obj.add_variable(self.nid(f"{base}/{group}/{name}"),
                                             ua.QualifiedName(name, self.idx), math.nan,
                                             ua.VariantType.Double)
                await var.add_property(self.nid(f"{base}/{group}/{name}/EngineeringUnits"),
                                       ua.QualifiedName("EngineeringUnits", 0),
                                       eu_information(unit))
                values[group, name] = var
        nodes = FeederNodes(node, values, {}, {})
        alarms = await node.add_folder(self.nid(f"{base}/Alarms"),
                                       ua.QualifiedName("Alarms", self.idx))
        for rule in DEFAULT_RULES:
            await self._add_condition(alarms, nodes, f.feeder_id, rule)
        self.feeders[f.feeder_id] = nodes
        return nodes

    async def _add_condition(self, alarms: Node, nodes: FeederNodes, feeder_id: int,
                             rule: str) -> None:
        path = f"feeder/{feeder_id}/Alarms/{rule}"
        condition = await alarms.add_object(self.nid(path), ua.QualifiedName(rule, self.idx))
        initial: dict[str, Any] = {"State": lifecycle.NORMAL, "Active": False, "Acked": True,
                                   "Shelved": False,
                                   "Priority": DEFAULT_RULES[rule].priority,
                                   "Severity": SEVERITY[DEFAULT_RULES[rule].priority]}
        nodes.conditions[rule] = {
            name: await condition.add_variable(self.nid(f"{path}/{name}"),
                                               ua.QualifiedName(name, self.idx), value)
            for name, value in initial.items()}
        nodes.condition_ids[rule] = condition.nodeid
        self.by_condition[condition.nodeid] = (feeder_id, rule)

    async def update(self, states: list[FeederLive]) -> None:
        """Write what changed (a write is a data change for the subscribers)."""
        for f in states:
            nodes = self.feeders.get(f.feeder_id) or await self.add_feeder(f)
            for group, variables in VARIABLES.items():
                for name, _, get in variables:
                    await _write_if_changed(nodes, (group, name), nodes.values[group, name],
                                            *get(f))
            for alarm in f.alarms:
                await self._update_condition(nodes, alarm)

    async def _update_condition(self, nodes: FeederNodes, alarm: AlarmState) -> None:
        variables = nodes.conditions.get(alarm.rule)
        if variables is None:
            return
        current = {"State": alarm.state, "Active": alarm.active, "Acked": alarm.acked,
                   "Shelved": alarm.shelved, "Priority": alarm.priority,
                   "Severity": SEVERITY.get(alarm.priority, 1)}
        for name, value in current.items():
            key = (alarm.rule, name)
            if nodes.last.get(key) != value:
                await variables[name].write_value(value)
                nodes.last[key] = value

    async def raise_event(self, row: JournalRow, states: dict[int, FeederLive]) -> None:
        """One ``AlarmConditionType`` event for one journal entry."""
        nodes = self.feeders.get(row.feeder_id)
        condition_id = nodes.condition_ids.get(row.rule) if nodes else None
        if nodes is None or condition_id is None:
            return
        live = states.get(row.feeder_id)
        name = live.name if live else str(row.feeder_id)
        # a fresh event per entry: asyncua queues the object itself for each subscription, so
        # filling one shared object for the next entry would rewrite events not yet sent
        event = self.events.event = copy.deepcopy(self.event_template)
        alarm = next((a for a in live.alarms if a.rule == row.rule), None) if live else None
        hidden = (lifecycle.SHELVED, lifecycle.SUPPRESSED, lifecycle.OUT_OF_SERVICE)
        active = row.state in (lifecycle.UNACK, lifecycle.ACKED) or (
            row.state in hidden and alarm is not None and alarm.active)
        acked = row.state not in (lifecycle.UNACK, lifecycle.RTN_UNACK)
        event.SourceNode, event.SourceName = nodes.node.nodeid, name
        event.ConditionName, event.Severity = row.rule, SEVERITY.get(row.priority, 1)
        event.NodeId = condition_id
        event.Retain = row.state != lifecycle.NORMAL
        event.ClientUserId = row.actor
        for state, value, texts in (("ActiveState", active, ("Active", "Inactive")),
                                    ("AckedState", acked, ("Acknowledged", "Unacknowledged")),
                                    ("EnabledState", row.state != lifecycle.OUT_OF_SERVICE,
                                     ("Enabled", "Disabled")),
                                    ("SuppressedState", row.state == lifecycle.SUPPRESSED,
                                     ("Suppressed", "Unsuppressed")),
                                    ("OutOfServiceState", row.state == lifecycle.OUT_OF_SERVICE,
                                     ("Out of service", "In service"))):
            setattr(event, f"{state}/Id", value)
            setattr(event, state, ua.LocalizedText(texts[0] if value else texts[1]))
        event.SuppressedOrShelved = row.state in (lifecycle.SHELVED, lifecycle.SUPPRESSED)
        await self.events.trigger(time_attr=from_us(row.event_us),
                                  message=f"{row.rule} {row.event}: {row.message}")
        self.last_event[row.feeder_id, row.rule] = bytes(event.EventId.Value)

    async def acknowledge(self, parent: ua.NodeId, *args: ua.Variant) -> ua.StatusCode | list[Any]:
        """``Acknowledge(EventId, Comment)`` on a condition: the REST API's acknowledge."""
        caller = _caller.get()
        target = self.by_condition.get(parent)
        if caller is None or ACK_SCOPE not in caller.scopes:
            return ua.StatusCode(ua.StatusCodes.BadUserAccessDenied)
        if target is None:
            return ua.StatusCode(ua.StatusCodes.BadNodeIdUnknown)
        if len(args) != 2:
            return ua.StatusCode(ua.StatusCodes.BadArgumentsMissing)
        event_id, comment = args[0].Value, args[1].Value
        if self.last_event.get(target) != bytes(event_id or b""):
            return ua.StatusCode(ua.StatusCodes.BadEventIdUnknown)
        text = comment.Text if isinstance(comment, ua.LocalizedText) else str(comment or "")
        try:
            await asyncio.to_thread(self._acknowledge, *target, caller.actor, text or "")
        except ConflictError:
            return ua.StatusCode(ua.StatusCodes.BadConditionBranchAlreadyAcked)
        except NotFoundError:
            return ua.StatusCode(ua.StatusCodes.BadNodeIdUnknown)
        return []

    def _acknowledge(self, feeder_id: int, rule: str, actor: str, comment: str) -> None:
        with self.runtime.sessions() as session:
            actions.acknowledge(session, feeder_id, rule, actor, comment)
            session.commit()


async def _write_if_changed(nodes: FeederNodes, key: tuple[str, str], node: Node,
                            value: float | None, source_time: datetime | None) -> None:
    if nodes.last.get(key) == (value, source_time):
        return
    nodes.last[key] = (value, source_time)
    if value is None:
        data = ua.DataValue(ua.Variant(math.nan, ua.VariantType.Double),
                            StatusCode=ua.StatusCode(ua.StatusCodes.BadNoData))
    else:
        data = ua.DataValue(ua.Variant(float(value), ua.VariantType.Double),
                            SourceTimestamp=source_time or datetime.now(UTC),
                            ServerTimestamp=datetime.now(UTC))
    await node.write_value(data)


async def build_server(runtime: Runtime) -> tuple[Server, PlugWatchSpace]:
    server = Server(user_manager=KeyUsers(runtime))
    await server.init()
    server.set_endpoint(runtime.settings.opcua_endpoint)
    server.set_server_name("PlugWatch")
    server.set_security_policy([ua.SecurityPolicyType.NoSecurity],
                               permission_ruleset=CallerRules())
    server.set_identity_tokens([ua.UserNameIdentityToken])
    idx = await server.register_namespace(NAMESPACE)
    root = await server.nodes.objects.add_object(ua.NodeId("plugwatch", idx),
                                                 ua.QualifiedName("PlugWatch", idx))
    feeders = await root.add_folder(ua.NodeId("feeders", idx), ua.QualifiedName("Feeders", idx))
    space = PlugWatchSpace(runtime, server, idx, feeders)
    space.events = await server.get_event_generator(ua.ObjectIds.AlarmConditionType,
                                                    server.nodes.server)
    space.event_template = copy.deepcopy(space.events.event)
    server.link_method(server.get_node(ua.NodeId(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge)),
                       space.acknowledge)
    return server, space


async def serve_opcua(runtime: Runtime, stopped: asyncio.Event) -> None:
    """The OPC UA server on ``PLUGWATCH_OPCUA_ENDPOINT`` until ``stopped``."""
    feed = LiveFeed(runtime)
    feed.start_from_now()
    server, space = await build_server(runtime)
    await space.update(await asyncio.to_thread(feed.states))
    async with server:
        log.info("OPC UA on %s", runtime.settings.opcua_endpoint)
        while True:
            # the journal before the state: when a client sees an event, the variables it
            # reads next already show that transition
            rows = await asyncio.to_thread(feed.journal)
            states = await asyncio.to_thread(feed.states)
            await space.update(states)
            by_id = {f.feeder_id: f for f in states}
            for row in rows:
                await space.raise_event(row, by_id)
                feed.consumed(row)
            if await pause(stopped, runtime.settings.integrations_poll_s):
                break

