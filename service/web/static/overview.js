/* Plant overview: one tile per feeder from GET /v1/overview, kept live by the event stream. */
"use strict";
(async () => {
  const CHANNELS = ["screw_torque_nm", "reactor_pressure_pa", "screw_speed_rad_s"];
  const tiles = new Map();   // feeder_id -> the tile's latest data (bounded: one per feeder)
  const board = document.getElementById("tiles");

  /** A channel's latest value and its time [ms], whichever shape the API gives it in. */
  function latest(tile, channel) {
    const v = tile[channel];
    if (v === null || v === undefined) return { value: null, at: null };
    if (typeof v === "number") {
      const ageS = tile[`${channel.replace(/_(nm|pa|rad_s)$/, "")}_age_s`] ?? tile.age_s;
      return { value: v, at: ageS === undefined || ageS === null ? null : fetchedAt - ageS * 1e3 };
    }
    const at = v.time ? Date.parse(v.time) : (v.age_s !== undefined ? fetchedAt - v.age_s * 1e3 : null);
    return { value: v.value, at };
  }
  let fetchedAt = Date.now();

  /** A moving-analog bar: the band as a darker range, the value as a pointer, limits as
      ticks. The scale reaches twice the band's top (normal running fills a readable part of
      it), further only when the value or a limit near it needs more. */
  function bar(value, low, high, limits, normalTop) {
    if (value === null || value === undefined) return '<div class="bar unknown"></div>';
    const known = limits.filter((l) => l !== null && l !== undefined);
    let top = Math.max(normalTop || 0, value * 1.08);
    if (!top) return '<div class="bar unknown"></div>';
    if (known.some((l) => l < top * 1.6)) top = Math.max(top, ...known.map((l) => l * 1.05));
    const pct = (x) => `${Math.min(100, Math.max(0, (100 * x) / top)).toFixed(2)}%`;
    const band = low !== null && high !== null && low !== undefined && high !== undefined
      ? `<div class="band" style="left:${pct(low)};width:calc(${pct(high)} - ${pct(low)})"></div>` : "";
    const marks = known.filter((l) => l <= top).map((l, i) => `<div class="limit${i ? " hh" : ""}" style="left:${pct(l)}"></div>`).join("");
    return `<div class="bar">${band}${marks}<div class="ptr" style="left:${pct(value)}"></div></div>`;
  }

  function render(tile) {
    const torque = latest(tile, "screw_torque_nm");
    const pressure = latest(tile, "reactor_pressure_pa");
    const speed = latest(tile, "screw_speed_rad_s");
    const freshest = Math.max(...[torque.at, pressure.at, speed.at].filter((t) => t !== null), -Infinity);
    const ageS = Number.isFinite(freshest) ? (Date.now() - freshest) / 1e3 : null;
    const worst = tile.worst_alarm;
    const abnormal = !!worst;
    let el = board.querySelector(`[data-feeder-id="${tile.feeder_id}"]`);
    if (!el) {
      el = document.createElement("a");
      el.className = "tile";
      el.dataset.feederId = tile.feeder_id;
      el.href = `/feeders/${tile.feeder_id}`;
      board.append(el);
    }
    el.className = `tile${abnormal ? ` abnormal p-${worst.priority}` : ""}${tile.stale ? " stale" : ""}`;
    el.dataset.state = abnormal ? "abnormal" : "normal";
    el.dataset.priority = abnormal ? worst.priority : "";
    const counts = tile.active_alarm_counts || {};
    const more = Object.values(counts).reduce((a, b) => a + b, 0);
    const band = (tile.band_low_nm ?? null) !== null
      ? `${PW.num(tile.band_low_nm)}–${PW.num(tile.band_high_nm)}` : "not yet calibrated";
    el.innerHTML = `<div class="head">
        ${abnormal ? PW.prio(worst.priority, worst.state !== "acknowledged") : ""}
        <span class="name">${PW.esc(tile.name)}</span>
        <span class="fresh" title="age of the newest reading">${tile.stale ? "STALE " : ""}${PW.age(ageS).replace(" ", "\u00a0")}</span></div>
      <div class="barlabel"><span>Torque <b>${PW.num(torque.value)}</b> N·m</span><span>band ${band}</span></div>
      ${bar(torque.value, tile.band_low_nm, tile.band_high_nm, [tile.torque_high_nm, tile.torque_high_high_nm],
        2 * (tile.band_high_nm || tile.expected_torque_nm || torque.value || 0))}
      <div class="barlabel"><span>Plug pressure <b>${PW.mpa(tile.inferred_plug_pressure_pa)}</b> MPa</span>
        <span>limit ${PW.mpa(tile.plug_pressure_limit_pa)}</span></div>
      ${bar(tile.inferred_plug_pressure_pa, null, null, [tile.plug_pressure_limit_pa], (tile.plug_pressure_limit_pa || 0) * 1.05)}
      <div class="barlabel"><span>Reactor <b>${PW.kpa(pressure.value)}</b> kPa</span>
        <span>Speed <b>${PW.num(speed.value, 2)}</b> rad/s</span></div>
      <div class="alarmline">${abnormal
        ? `${PW.esc(worst.title)}${more > 1 ? ` (+${more - 1} more)` : ""}`
        : "No active alarms"}</div>`;
  }

  async function load() {
    const overview = await PW.api("/v1/overview");
    fetchedAt = Date.parse(overview.time) || Date.now();
    document.getElementById("overview-time").textContent = `as of ${PW.time(overview.time)} UTC`;
    document.getElementById("no-feeders").hidden = overview.feeders.length > 0;
    const ids = new Set(overview.feeders.map((t) => String(t.feeder_id)));
    board.querySelectorAll(".tile").forEach((el) => { if (!ids.has(el.dataset.feederId)) el.remove(); });
    tiles.clear();
    for (const tile of overview.feeders) { tiles.set(tile.feeder_id, tile); render(tile); }
    board.dataset.loaded = "true";
    if (!document.body.dataset.overviewRender) document.body.dataset.overviewRender = String(performance.now());
  }

  /** A live reading: the tile's values now, without waiting for the next overview. */
  function onReading(event) {
    const tile = tiles.get(event.feeder_id);
    if (!tile) return;
    for (const channel of CHANNELS) {
      const v = event.channels[channel];
      if (v !== undefined && v !== null) tile[channel] = { value: v, time: event.time, age_s: 0 };
    }
    tile.stale = false;
    render(tile);
  }

  await Promise.all([PW.start("overview"), load()]);  // the tiles need no session to fetch
  const reloadSoon = PW.debounce(() => load().catch(console.warn), 150);
  PW.events([], { reading: onReading, alarm: reloadSoon, reset: reloadSoon });
  setInterval(() => load().catch(console.warn), 10000);  // inferred pressure, band, staleness
  setInterval(() => tiles.forEach(render), 1000);        // ages
})();
