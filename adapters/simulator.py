"""The simulated plant: a compression screw feeder driven by the model, as its drive reports it.

True screw torque is a hidden calibration factor × the model's torque for the current feedstock
and reactor pressure, times the plug state a scenario sets (densification, feed starvation, the
breakaway of a restart with the system full), through the drive's first-order dynamics. The
material may wander: its internal friction angle and the reactor pressure following slow random
(Ornstein-Uhlenbeck) processes, as real feedstock does. The
drive reports it with noise, quantised to per-mille of rated torque (CiA 402 object 0x6077).
A :class:`Scenario` is a list of :class:`Event` on simulated time; :func:`simulate` turns one
into readings, vectorised per channel with numpy and deterministic for a seed;
:class:`SimulatorAdapter` paces them on the wall clock. docs/simulator.md has the timelines.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from functools import lru_cache
from typing import Any, ClassVar, Literal, overload

import numpy as np
import numpy.typing as npt
from scipy.signal import lfilter, lfilter_zi

from adapters.base import Adapter, AdapterConfigError, AdapterOptions, Sink
from core.drive import DEMO_DRIVE
from core.reading import Reading
from model import (
    Feedstock,
    Geometry,
    Scene,
    demo_feedstock,
    demo_geometry,
    evaluate,
    evaluate_batch,
)

Array = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]

SIMULATED_CHANNELS = ("screw_torque_nm", "motor_torque_pct", "reactor_pressure_pa",
                      "screw_speed_rad_s")
"""Channels the plant can emit, in the order a sample's readings are yielded"""
LEVELS = ("reactor_pressure_ratio", "densification", "starvation", "speed_ratio")
"""Plant quantities an event moves, each a multiplier: reactor pressure and screw speed relative
to the config's setpoints, densification and starvation multiplying true torque [-]"""
FAULTS = ("stuck", "spikes", "nan", "dropout", "bus_off")
"""Sensor-fault overlays: they change what is reported, never the plant"""
WANDERS = ("internal_friction_angle_deg", "reactor_pressure")
"""What a ``wander`` event moves: the feedstock's internal friction angle φ_i (added, [deg]) or
the reactor pressure (multiplied by exp of the process, [-])"""
KINDS = (*LEVELS, "feedstock", "breakaway", "wander", *FAULTS)
SHAPES = ("linear", "geometric", "first_order")
"""How a level moves to its target: linearly or geometrically over ``over_s``, or as a first-order
approach with time constant ``tau_s``"""
_NOISE_STREAM = {"torque": 0, "pressure": 1, "speed": 2}
"""RNG stream per measured quantity, so choosing channels or adding faults keeps the noise"""
_FAULT_STREAM = 1000
_WANDER_STREAM = {"internal_friction_angle_deg": 2000, "reactor_pressure": 2100}
"""RNG stream per wandering quantity (+ n for its n-th event), independent of the other events,
so adding a fault to a wandering run leaves the wander as it was"""
_SAME_READING = {"screw_torque_nm": ("screw_torque_nm", "motor_torque_pct"),
                 "motor_torque_pct": ("screw_torque_nm", "motor_torque_pct")}
"""Channels that are one drive reading (one per-mille count): a fault on one hits both"""


@dataclass(frozen=True)
class PlantConfig:
    """The simulated feeder, its drive and its instruments (defaults: the demo feeder)."""

    feeder_id: int = 1
    geometry: Geometry = field(default_factory=demo_geometry)
    feedstock: Feedstock = field(default_factory=demo_feedstock)
    hidden_k: float = 0.3
    """True / model torque: the thesis found the model overpredicts [-]"""
    rated_screw_torque_nm: float = DEMO_DRIVE.rated_screw_torque_nm
    """Motor rated torque × gear ratio × efficiency (default: the demo drive) [N·m]"""
    rated_speed_rad_s: float = DEMO_DRIVE.rated_screw_speed_rad_s
    """Rated screw speed [rad/s]"""
    speed_rad_s: float = 5.0
    """Screw speed setpoint [rad/s]"""
    reactor_pressure_pa: float = 2.73e5
    """Reactor pressure setpoint: Table 7.3's mean backpressure [Pa]"""
    tau_s: float = 0.5
    """Drive time constant, for torque and speed [s]"""
    torque_limit_fraction: float = 1.0
    """Drive torque limit as a fraction of rated; a load beyond it stalls the screw [-]"""
    torque_noise_rel: float = 0.01
    """Torque noise std relative to the true torque [-]"""
    torque_noise_floor_nm: float = 1.0
    """Torque noise std at zero torque (a drive's reading never sits still) [N·m]"""
    torque_steps_per_rated: int = 1000
    """Torque resolution: CiA 402 reports per-mille of rated [-]"""
    pressure_noise_rel: float = 0.002
    """Reactor pressure transmitter noise std relative to the pressure [-]"""
    pressure_quantum_pa: float = 100.0
    """Reactor pressure resolution; 0 = none [Pa]"""
    speed_noise_rad_s: float = 0.005
    """Speed noise std [rad/s]"""
    speed_quantum_rad_s: float = 0.001
    """Speed resolution; 0 = none [rad/s]"""
    sample_rate_hz: float = 10.0
    """Samples per second on every channel [Hz]"""
    channels: tuple[str, ...] = SIMULATED_CHANNELS
    """Channels emitted (the service derives screw_torque_nm from motor_torque_pct too)"""
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("hidden_k", "rated_screw_torque_nm", "rated_speed_rad_s", "tau_s",
                     "torque_limit_fraction", "sample_rate_hz", "torque_steps_per_rated"):
            _require(name, getattr(self, name) > 0, "must be > 0")
        for name in ("speed_rad_s", "reactor_pressure_pa", "torque_noise_rel",
                     "torque_noise_floor_nm", "pressure_noise_rel", "pressure_quantum_pa",
                     "speed_noise_rad_s", "speed_quantum_rad_s"):
            _require(name, getattr(self, name) >= 0, "must be >= 0")
        unknown = set(self.channels) - set(SIMULATED_CHANNELS)
        _require("channels", not unknown and bool(self.channels),
                 f"must be some of {', '.join(SIMULATED_CHANNELS)}; got {sorted(unknown)}")

    @property
    def torque_step_nm(self) -> float:
        """One count of the drive's torque reading [N·m]"""
        return self.rated_screw_torque_nm / self.torque_steps_per_rated


def _require(name: str, ok: bool, reason: str) -> None:
    if not ok:
        raise AdapterConfigError(f"simulator {name}: {reason}")


@dataclass(frozen=True)
class Event:
    """Something that happens at ``at_s`` of simulated time [s]; ``params`` by kind:

    - a level (:data:`LEVELS`): ``to`` [-], ``shape`` (:data:`SHAPES`), ``over_s`` or ``tau_s``;
    - ``feedstock``: ``feedstock`` (a :class:`~model.Feedstock`), ``over_s`` to blend in [s];
    - ``breakaway``: ``peak_fraction_of_rated`` [-], ``hold_s``, ``decay_s`` [s];
    - ``wander``: ``quantity`` (:data:`WANDERS`), ``std`` (stationary standard deviation, in
      the quantity's unit), ``tau_s`` (correlation time [s]);
    - a fault (:data:`FAULTS`): ``channel`` (None: all, bus_off only; either torque channel
      means both, one drive reading), ``for_s`` [s], ``probability`` per sample [-],
      ``factor`` (spikes) [-].
    """

    at_s: float
    kind: str
    params: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _require("event.kind", self.kind in KINDS, f"unknown {self.kind!r}; known: "
                 f"{', '.join(KINDS)}")
        _require("event.at_s", math.isfinite(self.at_s) and self.at_s >= 0,
                 f"must be finite and >= 0, got {self.at_s}")
        if self.kind == "wander":
            _require("event.quantity", self.params.get("quantity") in WANDERS,
                     f"wander needs one of {', '.join(WANDERS)}, got "
                     f"{self.params.get('quantity')!r}")
            _require("event.tau_s", float(self.params.get("tau_s", 0)) > 0, "must be > 0")
            _require("event.std", float(self.params.get("std", -1)) >= 0, "must be >= 0")
        channel = self.params.get("channel")
        if self.kind in FAULTS and not (channel is None and self.kind == "bus_off"):
            _require("event.channel", channel in SIMULATED_CHANNELS,
                     f"{self.kind} needs one of {', '.join(SIMULATED_CHANNELS)}, got {channel!r}")

    def shifted(self, by_s: float) -> Event:
        """The same event ``by_s`` later [s]."""
        return Event(self.at_s + by_s, self.kind, self.params)


@dataclass(frozen=True)
class Scenario:
    """A timeline of events; ``a + b`` runs both, ``a.shifted(s)`` delays one."""

    name: str
    doc: str
    """What happens and what it should raise"""
    events: tuple[Event, ...] = ()
    duration_s: float = 600.0
    """Natural length of the timeline [s]"""
    healthy_s: float = 120.0
    """Length of the healthy opening, to fit a calibration on [s]"""
    alarms: frozenset[str] = frozenset()
    """Alarm rules (service.alarms.rules) the timeline is meant to raise"""

    def __add__(self, other: Scenario) -> Scenario:
        return Scenario(f"{self.name}+{other.name}", f"{self.doc}\n\n{other.doc}",
                        tuple(sorted(self.events + other.events, key=lambda e: e.at_s)),
                        max(self.duration_s, other.duration_s),
                        min(self.healthy_s, other.healthy_s), self.alarms | other.alarms)

    def shifted(self, by_s: float) -> Scenario:
        """The same timeline ``by_s`` later, healthy until then [s]."""
        return Scenario(self.name, self.doc, tuple(e.shifted(by_s) for e in self.events),
                        self.duration_s + by_s, self.healthy_s + by_s, self.alarms)


# --------------------------------------------------------------------- event constructors


def ramp(at_s: float, quantity: str, to: float, over_s: float = 0.0,
         shape: str = "linear") -> Event:
    """Move a level (:data:`LEVELS`) to ``to`` [-] over ``over_s`` [s] (0: a step)."""
    _require("ramp.quantity", quantity in LEVELS, f"must be one of {', '.join(LEVELS)}")
    _require("ramp.shape", shape in ("linear", "geometric"), "must be linear or geometric")
    return Event(at_s, quantity, {"to": to, "over_s": over_s, "shape": shape})


def settle(at_s: float, quantity: str, to: float, tau_s: float) -> Event:
    """Move a level to ``to`` [-] as a first-order approach with time constant ``tau_s`` [s]."""
    _require("settle.quantity", quantity in LEVELS, f"must be one of {', '.join(LEVELS)}")
    return Event(at_s, quantity, {"to": to, "tau_s": tau_s, "shape": "first_order"})


def change_feedstock(at_s: float, feedstock: Feedstock, over_s: float = 60.0) -> Event:
    """Blend a new feedstock in over ``over_s``, about the screw's residence time [s]."""
    return Event(at_s, "feedstock", {"feedstock": feedstock, "over_s": over_s})


def stop(at_s: float) -> Event:
    """Stop the screw at ``at_s`` [s]."""
    return ramp(at_s, "speed_ratio", 0.0)


def restart_full(at_s: float, peak_fraction_of_rated: float = 0.88, hold_s: float = 10.0,
                 decay_s: float = 15.0) -> tuple[Event, Event]:
    """Restart at ``at_s`` [s] against a full, compacted screw: torque jumps to the peak
    [fraction of rated], holds ``hold_s`` [s], then decays with ``decay_s`` [s]."""
    return (ramp(at_s, "speed_ratio", 1.0),
            Event(at_s, "breakaway", {"peak_fraction_of_rated": peak_fraction_of_rated,
                                      "hold_s": hold_s, "decay_s": decay_s}))


def wander(at_s: float, quantity: str, std: float, tau_s: float) -> Event:
    """From ``at_s`` [s] on, ``quantity`` (:data:`WANDERS`) follows an Ornstein-Uhlenbeck
    process: stationary from its start, standard deviation ``std`` (φ_i: [deg]; reactor
    pressure: of the log, [-]), correlation time ``tau_s`` [s]."""
    return Event(at_s, "wander", {"quantity": quantity, "std": std, "tau_s": tau_s})


def fault(at_s: float, kind: str, for_s: float, channel: str | None = None,
          probability: float = 1.0, factor: float = 5.0) -> Event:
    """A sensor fault on ``channel`` from ``at_s`` for ``for_s`` [s], hitting each sample with
    ``probability`` [-]; spikes multiply the value by ``factor`` [-]."""
    _require("fault.kind", kind in FAULTS, f"must be one of {', '.join(FAULTS)}")
    return Event(at_s, kind, {"for_s": for_s, "channel": channel, "probability": probability,
                              "factor": factor})


# ------------------------------------------------------------------------------ the plant


@lru_cache(maxsize=64)
def model_torque_nm_per_pa(geometry: Geometry, feedstock: Feedstock) -> float:
    """The model's total screw torque per pascal of reactor pressure [N·m/Pa]."""
    scene = Scene(geometry, feedstock, backpressure_pa=1.0)
    return float(evaluate(scene).per_unit.torque_nm_per_pa.total_nm)


def plant_torque_nm(config: PlantConfig, reactor_pressure_pa: float, densification: float = 1.0,
                    starvation: float = 1.0) -> float:
    """True steady screw torque of the plant's feedstock at a reactor pressure [Pa] [N·m]."""
    unit = model_torque_nm_per_pa(config.geometry, config.feedstock)
    return config.hidden_k * unit * reactor_pressure_pa * densification * starvation


@dataclass(frozen=True)
class PlantState:
    """The true plant on the sample grid (what the instruments then measure)."""

    t_s: Array
    """Sample times from the start [s]"""
    reactor_pressure_pa: Array
    torque_nm: Array
    """True screw torque, after the drive dynamics [N·m]"""
    speed_rad_s: Array
    """True screw speed, after the drive dynamics [rad/s]"""


def plant_state(config: PlantConfig, scenario: Scenario, duration_s: float) -> PlantState:
    """Run the plant through the scenario for ``duration_s`` [s] (noise-free)."""
    _require("duration_s", math.isfinite(duration_s) and duration_s > 0, "must be > 0")
    t = np.arange(max(1, math.ceil(duration_s * config.sample_rate_hz - 1e-9)))
    t_s = t / config.sample_rate_hz
    events = [e for e in sorted(scenario.events, key=lambda e: e.at_s) if e.at_s < duration_s]
    pressure = (config.reactor_pressure_pa * _level(t_s, events, "reactor_pressure_ratio")
                * np.exp(_wander(config, t_s, events, "reactor_pressure")))
    unit = _torque_per_pa(config, t_s, events)
    base = (config.hidden_k * unit * pressure * _level(t_s, events, "densification")
            * _level(t_s, events, "starvation"))
    speed_set = config.speed_rad_s * _level(t_s, events, "speed_ratio")
    load = base * _breakaway(config, t_s, events, base) * (speed_set > 0)
    load, speed_set = _stall(load, speed_set, config.torque_limit_fraction
                             * config.rated_screw_torque_nm)
    dt_s = 1.0 / config.sample_rate_hz
    return PlantState(t_s, pressure, _lag(load, dt_s, config.tau_s),
                      _lag(speed_set, dt_s, config.tau_s))


def _first_at(t_s: Array, at_s: float) -> int:
    return int(np.searchsorted(t_s, at_s - 1e-9))


def _level(t_s: Array, events: list[Event], kind: str, initial: float = 1.0) -> Array:
    level = np.full(t_s.shape, initial)
    for event in events:
        if event.kind == kind:
            _move(level, t_s, event, float(event.params["to"]))
    return level


def _move(level: Array, t_s: Array, event: Event, to: float) -> None:
    """Move ``level`` from its value at the event to ``to``, from the event on (in place)."""
    i0 = _first_at(t_s, event.at_s)
    if i0 >= len(level):
        return
    start, since_s = level[i0], t_s[i0:] - event.at_s
    shape = event.params.get("shape", "linear")
    _require("event.shape", shape in SHAPES, f"must be one of {', '.join(SHAPES)}")
    if shape == "first_order":
        tau_s = float(event.params["tau_s"])
        _require("event.tau_s", tau_s > 0, "must be > 0")
        level[i0:] = to + (start - to) * np.exp(-since_s / tau_s)
        return
    over_s = float(event.params.get("over_s", 0.0))
    u = np.clip(since_s / over_s, 0.0, 1.0) if over_s > 0 else np.ones_like(since_s)
    if shape == "geometric":
        _require("event.to", start > 0 and to > 0, "a geometric ramp needs levels > 0")
        level[i0:] = start * (to / start) ** u
    else:
        level[i0:] = start + (to - start) * u


def _torque_per_pa(config: PlantConfig, t_s: Array, events: list[Event]) -> Array:
    """The model's torque per Pa of the material in the screw at each sample: each feedstock
    blended in over its ``over_s``, its φ_i wandering if a wander event says so."""
    phi_offset_deg = _wander(config, t_s, events, "internal_friction_angle_deg")
    unit = _unit_per_pa(config, config.feedstock, t_s, phi_offset_deg)
    for event in events:
        if event.kind == "feedstock":
            target = _unit_per_pa(config, event.params["feedstock"], t_s, phi_offset_deg)
            weight = np.zeros_like(t_s)
            _move(weight, t_s, event, 1.0)
            unit = unit + (target - unit) * weight
    return unit


def _unit_per_pa(config: PlantConfig, feedstock: Feedstock, t_s: Array,
                 phi_offset_deg: Array | None) -> Array:
    if phi_offset_deg is None:
        return np.full(t_s.shape, model_torque_nm_per_pa(config.geometry, feedstock))
    batch = evaluate_batch(config.geometry, 1.0, feedstock.wall_friction_angle_deg,
                           feedstock.internal_friction_angle_deg + phi_offset_deg,
                           feedstock.walker_case, feedstock.walker_shaft)
    return np.asarray(batch.total_torque_nm, dtype=np.float64)


@overload
def _wander(config: PlantConfig, t_s: Array, events: list[Event],
            quantity: Literal["reactor_pressure"]) -> Array: ...
@overload
def _wander(config: PlantConfig, t_s: Array, events: list[Event],
            quantity: str) -> Array | None: ...
def _wander(config: PlantConfig, t_s: Array, events: list[Event],
            quantity: str) -> Array | None:
    """The sum of the quantity's wander processes on the sample grid (None or zeros without
    any: the reactor pressure always gets an array)."""
    total: Array | None = None
    mine = [e for e in events if e.kind == "wander" and e.params["quantity"] == quantity]
    for n, event in enumerate(mine):
        i0 = _first_at(t_s, event.at_s)
        path = np.zeros_like(t_s)
        rng = np.random.default_rng((config.seed, _WANDER_STREAM[quantity] + n))
        path[i0:] = ornstein_uhlenbeck(len(t_s) - i0, 1.0 / config.sample_rate_hz,
                                       float(event.params["std"]),
                                       float(event.params["tau_s"]), rng)
        total = path if total is None else total + path
    if total is None and quantity == "reactor_pressure":
        return np.zeros_like(t_s)
    return total


def ornstein_uhlenbeck(n: int, dt_s: float, std: float, tau_s: float,
                       rng: np.random.Generator) -> Array:
    """An exact Ornstein-Uhlenbeck path of ``n`` samples ``dt_s`` apart [s], stationary from
    its first sample: x[0] ~ N(0, std²), x[i] = a x[i-1] + std √(1 − a²) ε[i], a = e^(−dt/τ).
    A shorter path is a prefix of a longer one from the same generator."""
    if n <= 0:
        return np.zeros(0)
    a = math.exp(-dt_s / tau_s)
    shocks = rng.standard_normal(n) * std
    shocks[1:] *= math.sqrt(1.0 - a * a)
    path, _ = lfilter([1.0], [1.0, -a], shocks, zi=np.zeros(1))
    return np.asarray(path, dtype=np.float64)


def _breakaway(config: PlantConfig, t_s: Array, events: list[Event], base: Array) -> Array:
    factor = np.ones_like(t_s)
    for event in (e for e in events if e.kind == "breakaway"):
        i0 = _first_at(t_s, event.at_s)
        if i0 >= len(t_s) or base[i0] <= 0:
            continue
        p = event.params
        peak = float(p["peak_fraction_of_rated"]) * config.rated_screw_torque_nm / base[i0]
        after_hold_s = np.maximum(0.0, t_s[i0:] - event.at_s - float(p["hold_s"]))
        factor[i0:] *= 1.0 + max(peak - 1.0, 0.0) * np.exp(-after_hold_s / float(p["decay_s"]))
    return factor


def _stall(load: Array, speed_set: Array, limit_nm: float) -> tuple[Array, Array]:
    """A load at the drive's limit seizes the screw: it stops, pushing at the limit."""
    over = np.flatnonzero((speed_set > 0) & (load >= limit_nm))
    if over.size == 0:
        return load, speed_set
    load, speed_set = load.copy(), speed_set.copy()
    load[over[0]:], speed_set[over[0]:] = limit_nm, 0.0
    return load, speed_set


def _lag(u: Array, dt_s: float, tau_s: float) -> Array:
    """First-order lag, exact for an input held over each sample: y[n] reaches 63 % of a step
    one time constant after it; the plant starts in steady state."""
    alpha = 1.0 - math.exp(-dt_s / tau_s)
    b, a = np.array([0.0, alpha]), np.array([1.0, alpha - 1.0])
    y, _ = lfilter(b, a, u, zi=lfilter_zi(b, a) * u[0])
    return np.asarray(y, dtype=np.float64)


# ------------------------------------------------------------------------ the instruments


def _quantise(x: Array, step: float) -> Array:
    return np.rint(x / step) * step if step > 0 else x


def measure(config: PlantConfig, state: PlantState) -> dict[str, Array]:
    """What the drive and the transmitter report for the true state, per channel."""
    n = len(state.t_s)

    def normal(stream: str) -> Array:
        return np.random.default_rng((config.seed, _NOISE_STREAM[stream])).standard_normal(n)

    torque_std_nm = np.hypot(config.torque_noise_rel * state.torque_nm,
                             config.torque_noise_floor_nm)
    counts = np.rint((state.torque_nm + torque_std_nm * normal("torque"))
                     / config.torque_step_nm)
    pressure = state.reactor_pressure_pa * (1.0 + config.pressure_noise_rel * normal("pressure"))
    speed = state.speed_rad_s + config.speed_noise_rad_s * normal("speed")
    return {"screw_torque_nm": counts * config.torque_step_nm,
            "motor_torque_pct": counts * (100.0 / config.torque_steps_per_rated),
            "reactor_pressure_pa": _quantise(pressure, config.pressure_quantum_pa),
            "screw_speed_rad_s": _quantise(speed, config.speed_quantum_rad_s)}


def _apply_faults(config: PlantConfig, t_s: Array, events: list[Event],
                  values: dict[str, Array], emitted: dict[str, Mask]) -> None:
    """Overlay the sensor faults on the reported values and emission masks (in place)."""
    for index, event in enumerate(events):
        if event.kind not in FAULTS:
            continue
        p = event.params
        end_s = event.at_s + float(p["for_s"])
        window = slice(_first_at(t_s, event.at_s), _first_at(t_s, end_s))
        if event.kind == "bus_off" and p.get("channel") is None:
            for mask in emitted.values():
                mask[window] = False
            continue
        rng = np.random.default_rng((config.seed, _FAULT_STREAM + index))
        hit = rng.random(len(t_s[window])) < p.get("probability", 1.0)
        # a fault on a channel this plant does not emit changes nothing
        for channel in _SAME_READING.get(p["channel"], (p["channel"],)):
            if channel in values:
                _fault(event.kind, values[channel], emitted[channel], window, hit, p)


def _fault(kind: str, value: Array, mask: Mask, window: slice, hit: Mask,
           params: Mapping[str, Any]) -> None:
    start = window.start
    if kind == "stuck":
        value[window] = value[max(start - 1, 0)]
    elif kind == "spikes":
        value[window] = np.where(hit, value[window] * params.get("factor", 5.0), value[window])
    elif kind == "nan":
        value[window] = np.where(hit, np.nan, value[window])
    elif kind == "dropout":
        mask[window] &= ~hit
    else:
        mask[window] = False


# ---------------------------------------------------------------------------- the readings


def scenario_named(name: str) -> Scenario:
    """The shipped scenario ``name`` (see :data:`SCENARIOS`)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise AdapterConfigError(f"simulator scenario: unknown {name!r}; known: "
                                 f"{', '.join(SCENARIOS)}") from None


def simulate_timed(config: PlantConfig, scenario: Scenario | str, duration_s: float,
                   start: datetime) -> Iterator[tuple[float, Reading]]:
    """Like :func:`simulate`, each reading with its simulated time from the start [s]."""
    _require("start", start.tzinfo is not None, "must be timezone-aware")
    plan = scenario_named(scenario) if isinstance(scenario, str) else scenario
    state = plant_state(config, plan, duration_s)
    measured = measure(config, state)
    values = {c: measured[c] for c in SIMULATED_CHANNELS if c in config.channels}
    emitted = {c: np.ones(len(state.t_s), dtype=bool) for c in values}
    events = sorted(plan.events, key=lambda e: e.at_s)
    _apply_faults(config, state.t_s, events, values, emitted)
    return _emit(config, state.t_s, start, values, emitted)


def _emit(config: PlantConfig, t_s: Array, start: datetime, values: dict[str, Array],
          emitted: dict[str, Mask]) -> Iterator[tuple[float, Reading]]:
    names = list(values)
    flat = np.flatnonzero(np.stack([emitted[c] for c in names], axis=1).ravel())
    samples, which = np.divmod(flat, len(names))
    table = np.stack([values[c] for c in names], axis=1).ravel()[flat].tolist()
    times_s = t_s.tolist()
    moments = [start + timedelta(microseconds=round(s * 1e6)) for s in times_s]
    feeder = config.feeder_id
    for sample, channel, value in zip(samples.tolist(), which.tolist(), table, strict=True):
        yield times_s[sample], Reading(feeder, moments[sample], names[channel], value,
                                       "simulator")


def simulate(config: PlantConfig, scenario: Scenario | str, duration_s: float,
             start: datetime) -> Iterator[Reading]:
    """The plant's readings over ``duration_s`` [s] from ``start`` (timezone-aware), in time
    order, source "simulator"; pure: the same arguments give the same readings."""
    return (reading for _, reading in simulate_timed(config, scenario, duration_s, start))


def default_start(duration_s: float, speed: float, now: datetime | None = None) -> datetime:
    """A start that keeps every reading's time at or before the wall clock when it is emitted
    (the service refuses readings from the future), for ``speed`` simulated s per wall s."""
    now = now or datetime.now(UTC)
    ahead = 1.0 if speed == 0 else max(0.0, 1.0 - 1.0 / speed)
    return now - timedelta(seconds=duration_s * ahead)


class SimulatorAdapter(Adapter):
    """The simulated plant as an adapter: readings are released as their simulated time comes.

    ``speed`` is simulated seconds per wall second (0: as fast as possible).
    """

    name: ClassVar[str] = "simulator"
    source: ClassVar[str] = "simulator"

    def __init__(self, sink: Sink, options: AdapterOptions | None = None, *,
                 config: PlantConfig, scenario: str | Scenario, duration_s: float,
                 start: datetime | None = None, speed: float = 1.0) -> None:
        super().__init__(sink, options)
        _require("speed", math.isfinite(speed) and speed >= 0, "must be >= 0 (0: unpaced)")
        _require("duration_s", math.isfinite(duration_s) and duration_s > 0, "must be > 0")
        self.config = config
        self.scenario = scenario_named(scenario) if isinstance(scenario, str) else scenario
        self.duration_s = duration_s
        self.speed = speed
        self.start = start or default_start(duration_s, speed)
        self._stream: Iterator[tuple[float, Reading]] | None = None
        self._next: tuple[float, Reading] | None = None
        self._wall0_s = 0.0

    def open(self) -> None:
        if self._stream is None:  # a reconnect resumes the same timeline
            self._stream = simulate_timed(self.config, self.scenario, self.duration_s,
                                          self.start)
            self._next = next(self._stream, None)
            self._wall0_s = time.monotonic()

    def receive(self, timeout_s: float) -> list[Reading] | None:
        if self.speed == 0:
            return self._take(math.inf, self.options.batch_size) if self._next else None
        clock_s = self._clock_s()
        due_s = self._next[0] if self._next is not None else self.duration_s
        if self._next is None and clock_s >= self.duration_s:
            return None
        if due_s > clock_s:
            time.sleep(min(timeout_s, (due_s - clock_s) / self.speed))
        return self._take(self._clock_s(), None)

    def close(self) -> None:
        """Nothing to release: the timeline stays, so a reopen resumes it."""

    def _clock_s(self) -> float:
        return (time.monotonic() - self._wall0_s) * self.speed

    def _take(self, until_s: float, limit: int | None) -> list[Reading]:
        """Readings due by ``until_s`` [s], about ``limit`` of them, never splitting a sample
        (a CAN encoder packs one sample's channels into shared frames)."""
        out: list[Reading] = []
        last_s = -math.inf
        while self._next is not None and self._next[0] <= until_s:
            if limit is not None and len(out) >= limit and self._next[0] != last_s:
                break
            last_s = self._next[0]
            out.append(self._next[1])
            self._next = next(self._stream, None) if self._stream is not None else None
        return out


# ------------------------------------------------------------------------------ scenarios

WETTER_STOVER = Feedstock(wall_friction_angle_deg=22.5, internal_friction_angle_deg=46.0,
                          name="wetter corn stover (illustrative: φ_w 22.5°, φ_i 46°)")
"""The feedstock_change batch (not a measured material): the model gives it 1.84 × the demo
stover's torque, past the band's ceiling (+60 %), but within the band from the blend's
midpoint once the service is told"""

PHI_WANDER_STD_DEG = 1.0
"""material_wander: stationary spread of the internal friction angle [deg] (±2° covers 95 %:
the model's torque moves by about ±20 % around the demo stover's 50°)"""
PHI_WANDER_TAU_S = 600.0
"""material_wander: its correlation time [s]"""
PRESSURE_WANDER_STD = 0.03
"""material_wander: stationary spread of the log of the reactor pressure [-]"""
PRESSURE_WANDER_TAU_S = 1200.0
"""material_wander: its correlation time [s]"""

_LOOSE = frozenset({"blowback_torque_below_model", "blowback_plug_loose"})


def _scenarios() -> dict[str, Scenario]:
    shipped = (
        Scenario("steady", "Steady running at the setpoints for 10 min: noise only. Raises "
                 "nothing.", (), 600.0, 600.0, frozenset()),
        Scenario("material_wander", "24 h of healthy running on real-looking feedstock: the "
                 f"internal friction angle wanders around its value (Ornstein-Uhlenbeck, "
                 f"spread {PHI_WANDER_STD_DEG:g}°, correlation time {PHI_WANDER_TAU_S:g} s: "
                 "torque moves by about ±20 % over tens of minutes) and so does the reactor "
                 f"pressure (spread {PRESSURE_WANDER_STD:.0%}, {PRESSURE_WANDER_TAU_S:g} s). "
                 "Healthy throughout; calibrate on its first 30 min. Raises nothing once the "
                 "band has learned the feeder; the faults of the other scenarios start from it "
                 "through on_wandering_baseline().",
                 (wander(0.0, "internal_friction_angle_deg", PHI_WANDER_STD_DEG,
                         PHI_WANDER_TAU_S),
                  wander(0.0, "reactor_pressure", PRESSURE_WANDER_STD, PRESSURE_WANDER_TAU_S)),
                 86400.0, 1800.0, frozenset()),
        Scenario("feedstock_change", "Healthy for 3 min, then a wetter stover (1.84 × the "
                 "model torque) blends in over 60 s and runs on to 8 min. With the old "
                 "feedstock's model the torque leaves the band (seizure_torque_above_model); "
                 "told of the new feedstock from the blend's midpoint (210 s) on, nothing.",
                 (change_feedstock(180.0, WETTER_STOVER, over_s=60.0),), 480.0, 180.0,
                 frozenset({"seizure_torque_above_model"})),
        Scenario("densification_seizure", "Healthy for 2 min, then the plug densifies: torque "
                 "grows geometrically to 25 × over 8 min, leaving the provisional band within "
                 "a minute and a half, passing 80 % then 95 % of rated after ~7 min, and seizes at "
                 "the drive's torque limit (speed falls to 0) at ~9.6 min.",
                 (ramp(120.0, "densification", 25.0, over_s=480.0, shape="geometric"),), 660.0,
                 120.0, frozenset({"seizure_torque_above_model", "seizure_torque_high",
                                   "seizure_torque_high_high"})),
        Scenario("blown_plug", "Healthy for 2 min; the plug loosens (torque falls linearly to "
                 "35 % of expected over 3 min: below the band, then too loose), and at 5 min "
                 "it blows: torque dives > 60 % within 1 s while reactor pressure falls to 30 "
                 "% with a 1 s time constant. Runs to 7 min.",
                 (ramp(120.0, "densification", 0.35, over_s=180.0),
                  ramp(300.0, "densification", 0.02, over_s=0.2),
                  settle(300.0, "reactor_pressure_ratio", 0.3, tau_s=1.0)), 420.0, 120.0,
                 _LOOSE | {"blowback_blown_plug"}),
        Scenario("starved_feed", "Healthy for 2 min; a clogging chute starves the screw: torque "
                 "falls linearly to 40 % of expected over 2 min while the screw keeps turning "
                 "and reactor pressure holds. Runs to 7 min. Raises the below-band and "
                 "plug-loose alarms, not the blown plug.",
                 (ramp(120.0, "starvation", 0.4, over_s=120.0),), 420.0, 120.0,
                 _LOOSE),
        Scenario("restart_full", "Healthy for 2 min; the screw stops for 1 min, then restarts "
                 "with the system full: torque jumps to 88 % of rated, holds 10 s and decays "
                 "with 15 s (above the provisional band for ~45 s). Runs to 7 min.",
                 (stop(120.0), *restart_full(180.0)), 420.0, 120.0,
                 frozenset({"seizure_torque_above_model", "seizure_torque_high"})),
        Scenario("sensor_faults", "Healthy for 2 min, then: torque stuck 120-170 s; torque "
                 "spikes (5 ×, 2 % of samples) 200-260 s; NaN on 20 % of reactor-pressure "
                 "samples 280-340 s and on all torque samples 290-300 s; 30 % torque dropouts "
                 "360-420 s; reactor pressure stuck 440-490 s. Runs to 9 min. Raises the two "
                 "flat-line alarms (which suppress the model rules), no process alarm.",
                 (fault(120.0, "stuck", 50.0, "screw_torque_nm"),
                  fault(200.0, "spikes", 60.0, "screw_torque_nm", probability=0.02),
                  fault(280.0, "nan", 60.0, "reactor_pressure_pa", probability=0.2),
                  fault(290.0, "nan", 10.0, "screw_torque_nm"),
                  fault(360.0, "dropout", 60.0, "screw_torque_nm", probability=0.3),
                  fault(440.0, "stuck", 50.0, "reactor_pressure_pa")), 540.0, 120.0,
                 frozenset({"dq_flatline_screw_torque_nm", "dq_flatline_reactor_pressure_pa"})),
        Scenario("bus_off", "Healthy for 2 min; the bus goes off for 60 s (nothing at all is "
                 "emitted), then the reactor-pressure node alone is off for 50 s at 240-290 s. "
                 "Runs to 6 min. Raises the two staleness alarms, no process alarm.",
                 (fault(120.0, "bus_off", 60.0), fault(240.0, "bus_off", 50.0,
                                                       "reactor_pressure_pa")), 360.0, 120.0,
                 frozenset({"dq_stale_screw_torque_nm", "dq_stale_reactor_pressure_pa"})),
    )
    return {s.name: s for s in shipped}


SCENARIOS: dict[str, Scenario] = _scenarios()
"""The shipped scenarios by name; each one's ``doc`` is its timeline (docs/simulator.md)"""


def on_wandering_baseline(scenario: Scenario | str, at_s: float,
                          baseline: Scenario | str = "material_wander") -> Scenario:
    """``scenario``'s events from ``at_s`` [s] on (its healthy opening dropped), on a wandering
    baseline that runs from 0: a fault that starts from real-looking feedstock. The run lasts
    until the shifted scenario ends; its healthy part, to calibrate on, is the baseline's."""
    fault_plan = scenario_named(scenario) if isinstance(scenario, str) else scenario
    base = scenario_named(baseline) if isinstance(baseline, str) else baseline
    first_s = min((e.at_s for e in fault_plan.events), default=fault_plan.healthy_s)
    shift_s = at_s - first_s
    _require("at_s", shift_s >= 0, f"must be at least the fault's first event ({first_s:g} s)")
    events = tuple(sorted(base.events + tuple(e.shifted(shift_s) for e in fault_plan.events),
                          key=lambda e: e.at_s))
    return Scenario(f"{fault_plan.name}@{at_s:g}s+{base.name}",
                    f"{fault_plan.doc} (from {at_s:g} s, on {base.name})", events,
                    fault_plan.duration_s + shift_s, min(base.healthy_s, at_s),
                    fault_plan.alarms)

__all__ = ["FAULTS", "KINDS", "LEVELS", "SCENARIOS", "SIMULATED_CHANNELS", "WANDERS",
           "WETTER_STOVER", "Event", "PlantConfig", "PlantState", "Scenario",
           "SimulatorAdapter", "change_feedstock", "default_start", "fault", "measure",
           "model_torque_nm_per_pa", "on_wandering_baseline", "ornstein_uhlenbeck",
           "plant_state", "plant_torque_nm", "ramp", "restart_full", "scenario_named",
           "settle", "simulate", "simulate_timed", "stop", "wander"]
