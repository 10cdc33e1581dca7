/* Feeder page: uPlot trends from GET /v1/feeders/{id}/trend at the chart's width (zoom asks for
   finer data), the model profile, feedstock, calibration (recalibrate for admins), live facts. */
"use strict";
(async () => {
  const $ = (id) => document.getElementById(id);
  const feederId = Number(location.pathname.split("/")[2]);
  const RANGES = [["10 min", 600], ["1 h", 3600], ["6 h", 21600], ["24 h", 86400], ["7 d", 604800], ["30 d", 2592000]];
  const GREY = "#3a4047", ACCENT = "#2c5d8a";
  const PRIORITY_COLOUR = { critical: "#d0021b", high: "#f07d00", medium: "#f5c400", low: "#8a5cc2" };
  const LIVE_LAG_S = 5;  // a window ending within this of now follows the newest data
  let view = { start: 0, end: 0, live: true };
  let trend = null;
  let charts = [];
  let pickingWindow = false;
  let calWindow = null;
  let feeder = null;
  const facts = {};  // channel -> {value, time}: the newest values, one per channel

  // ---- the trends ----
  function chartWidth() { return Math.max(300, Math.floor($("chart-torque").clientWidth || 800)); }
  const nowS = () => Date.now() / 1e3;

  function transitionMarks(u) {
    if (!trend || !trend.transitions) return;
    const ctx = u.ctx;
    const [min, max] = [u.scales.x.min, u.scales.x.max];
    ctx.save();
    for (const t of trend.transitions) {
      const ts = Date.parse(t.time) / 1e3;
      if (ts < min || ts > max) continue;
      const x = Math.round(u.valToPos(ts, "x", true));
      const colour = PRIORITY_COLOUR[t.priority] || GREY;
      const returned = t.event === "cleared" || t.event === "returned_to_normal";
      if (!returned && t.event !== "activated" && t.event !== "re_alarm") continue;  // actions, comments
      ctx.strokeStyle = returned ? "#7b8189" : colour;
      ctx.lineWidth = 1.5 * devicePixelRatio;
      ctx.setLineDash(returned ? [3 * devicePixelRatio, 3 * devicePixelRatio] : []);
      ctx.beginPath();
      ctx.moveTo(x, u.bbox.top);
      ctx.lineTo(x, u.bbox.top + u.bbox.height);
      ctx.stroke();
      if (!returned) {  // a diamond at the top: an alarm mark is a shape, not colour alone
        const s = 5 * devicePixelRatio, y = u.bbox.top + s;
        ctx.setLineDash([]);
        ctx.fillStyle = colour;
        ctx.beginPath();
        ctx.moveTo(x, y - s); ctx.lineTo(x + s, y); ctx.lineTo(x, y + s); ctx.lineTo(x - s, y);
        ctx.closePath();
        ctx.fill();
      }
    }
    ctx.restore();
  }

  let lastSelect = "";
  function onSelect(u) {
    if (u.select.width < 3) return;
    const from = u.posToVal(u.select.left, "x"), to = u.posToVal(u.select.left + u.select.width, "x");
    const key = `${from.toFixed(1)}-${to.toFixed(1)}`;
    if (key === lastSelect) return;  // the synced charts report the same selection
    lastSelect = key;
    charts.forEach((c) => c.setSelect({ left: 0, width: 0, top: 0, height: 0 }, false));
    if (pickingWindow) { chooseCalibrationWindow(from, to); return; }
    view = { start: from, end: to, live: false };
    loadTrend();
  }

  /** Time-axis labels in UTC, 24 h: the clock, with the date where the day changes. */
  function timeTicks(u, splits) {
    const span = (u.scales.x.max || 0) - (u.scales.x.min || 0);
    const step = splits.length > 1 ? splits[1] - splits[0] : span;
    let day = "";
    return splits.map((ts) => {
      const text = PW.time(new Date(ts * 1e3).toISOString(), step < 60);
      const [date, clock] = text.split(" ");
      const label = span > 3 * 86400 ? date.slice(5) : (date !== day ? `${clock}\n${date.slice(5)}` : clock);
      day = date;
      return label;
    });
  }

  function options(title, series, height, extra = {}) {
    return {
      width: chartWidth(), height,
      cursor: { sync: { key: `feeder-${feederId}` }, drag: { x: true, y: false, setScale: false } },
      select: { show: true },
      scales: { x: { time: true } },
      axes: [
        { stroke: "#444", grid: { stroke: "#d0d3d6", width: 1 }, ticks: { stroke: "#b9bdc2" }, values: timeTicks, space: 70 },
        { stroke: "#444", grid: { stroke: "#d0d3d6", width: 1 }, ticks: { stroke: "#b9bdc2" }, size: 60 },
      ],
      series: [{ label: "time (UTC)", value: (u, v) => (v === null ? "—" : PW.time(new Date(v * 1e3).toISOString())) }, ...series],
      hooks: { draw: [transitionMarks], setSelect: [onSelect] },
      legend: { live: true },
      tzDate: (ts) => uPlot.tzDate(new Date(ts * 1e3), "Etc/UTC"),
      ...extra,
    };
  }

  const line = (label, stroke, more = {}) => ({ label, stroke, width: 1.5, points: { show: false }, ...more });
  const limitLine = (label) => line(label, GREY, { dash: [6, 4], width: 1.25 });
  const scaled = (xs, f) => (xs || []).map((v) => (v === null || v === undefined ? null : v * f));
  const constant = (n, v) => new Array(n).fill(v === undefined ? null : v);

  function chartData() {
    const n = trend.time_s.length;
    const L = trend.limits || {};
    return {
      torque: [trend.time_s, trend.band_high_nm, trend.band_low_nm, trend.expected_torque_nm,
        trend.screw_torque_nm_max, trend.screw_torque_nm_min, trend.screw_torque_nm_mean,
        constant(n, L.torque_high_nm), constant(n, L.torque_high_high_nm)],
      plug: [trend.time_s, scaled(trend.inferred_plug_pressure_pa, 1e-6), scaled(trend.predicted_plug_pressure_pa, 1e-6),
        constant(n, L.plug_pressure_high_pa === null || L.plug_pressure_high_pa === undefined ? null : L.plug_pressure_high_pa * 1e-6)],
      reactor: [trend.time_s, scaled(trend.reactor_pressure_pa, 1e-3)],
      speed: [trend.time_s, trend.screw_speed_rad_s],
    };
  }

  function buildCharts(data) {
    charts.forEach((c) => c.destroy());
    const torque = new uPlot(options("torque", [
      line("band high", "#9aa0a7", { width: 1 }), line("band low", "#9aa0a7", { width: 1 }),
      line("expected", "#5b6168", { dash: [2, 3], width: 1.5 }),
      line("max", "rgba(44,93,138,0.35)", { width: 1 }), line("min", "rgba(44,93,138,0.35)", { width: 1 }),
      line("measured", ACCENT, { width: 2 }),
      limitLine("high"), limitLine("high-high"),
    ], 230, { bands: [{ series: [1, 2], fill: "rgba(140,146,153,0.28)" }, { series: [4, 5], fill: "rgba(44,93,138,0.14)" }] }),
    data.torque, $("chart-torque"));
    const plug = new uPlot(options("plug", [
      line("inferred", ACCENT, { width: 2 }), line("predicted", "#5b6168", { dash: [2, 3] }), limitLine("limit"),
    ], 160), data.plug, $("chart-plug"));
    const reactor = new uPlot(options("reactor", [line("reactor pressure", ACCENT, { width: 1.75 })], 120),
      data.reactor, $("chart-reactor"));
    const speed = new uPlot(options("speed", [line("screw speed", ACCENT, { width: 1.75 })], 120),
      data.speed, $("chart-speed"));
    charts = [torque, plug, reactor, speed];
  }

  function showCharts() {
    const data = chartData();
    if (charts.length === 0) { buildCharts(data); return; }
    const keys = ["torque", "plug", "reactor", "speed"];
    charts.forEach((c, i) => {
      c.setData(data[keys[i]]);
      c.setScale("x", { min: view.start, max: view.end });
    });
  }

  let loading = null;
  async function loadTrend() {
    if (view.live) { const span = view.end - view.start || 3600; view.end = nowS(); view.start = view.end - span; }
    const points = chartWidth();
    const q = new URLSearchParams({
      start: new Date(view.start * 1e3).toISOString(), end: new Date(view.end * 1e3).toISOString(),
      points: String(Math.min(5000, Math.max(10, points))) });
    const asked = { ...view };
    const request = PW.api(`/v1/feeders/${feederId}/trend?${q}`);
    loading = request;
    const answer = await request;
    if (loading !== request) return;  // a newer request overtook this one
    trend = answer;
    view = { ...asked };
    showCharts();
    charts.forEach((c) => c.setScale("x", { min: view.start, max: view.end }));
    const bucket = trend.bucket_s ? `${PW.num(trend.bucket_s, trend.bucket_s < 10 ? 1 : 0)} s buckets` : "raw readings";
    $("trend-info").textContent = `${PW.time(trend.start)} – ${PW.time(trend.end)} UTC · ${bucket} · ` +
      `${trend.time_s.length} points · ${trend.transitions.length} alarm transitions` +
      `${view.live ? " · following live" : " · drag to zoom; ◀ ▶ to pan; Live to follow"}`;
    document.body.dataset.trendBucketS = String(trend.bucket_s);
    document.body.dataset.trendPoints = String(trend.time_s.length);
    document.body.dataset.trendLoaded = String(Date.now());
    const bucketArg = trend.bucket_s ? `&bucket=${encodeURIComponent(`${trend.bucket_s}s`)}` : "";
    $("csv").href = `/v1/feeders/${feederId}/readings/export?format=csv&start=${encodeURIComponent(trend.start)}` +
      `&end=${encodeURIComponent(trend.end)}${bucketArg}`;
    $("csv").setAttribute("download", `feeder-${feederId}-readings.csv`);
    highlightRange();
  }

  function setRange(seconds) { view = { start: nowS() - seconds, end: nowS(), live: true }; loadTrend(); }
  function pan(fraction) {
    const span = view.end - view.start;
    let end = view.end + span * fraction;
    const live = end >= nowS() - LIVE_LAG_S;
    if (live) end = nowS();
    view = { start: end - span, end, live };
    loadTrend();
  }
  function highlightRange() {
    const span = Math.round(view.end - view.start);
    document.querySelectorAll("#ranges button").forEach((b) =>
      b.classList.toggle("here", view.live && Math.abs(Number(b.dataset.s) - span) < 2));
    $("go-live").classList.toggle("here", view.live);
  }

  // ---- live facts ----
  function renderFacts() {
    const f = (label, value, unit, key) =>
      `<div class="fact" data-fact="${key}"><div class="l">${label}</div><div class="v">${value}<span class="u">${unit}</span></div></div>`;
    const v = (c) => (facts[c] ? facts[c].value : null);
    const tile = latestTile || {};
    $("facts").innerHTML = [
      f("Screw torque", PW.num(v("screw_torque_nm"), 1), "N·m", "screw_torque_nm"),
      f("Expected (calibrated)", PW.num(tile.expected_torque_nm, 1), "N·m", "expected"),
      f("Band", tile.band_low_nm === null || tile.band_low_nm === undefined ? "—" :
        `${PW.num(tile.band_low_nm)}–${PW.num(tile.band_high_nm)}`, "N·m", "band"),
      f("Plug pressure (inferred)", PW.mpa(tile.inferred_plug_pressure_pa), "MPa", "inferred"),
      f("Plug pressure limit", PW.mpa(tile.plug_pressure_limit_pa), "MPa", "limit"),
      f("Reactor pressure", PW.kpa(v("reactor_pressure_pa"), 1), "kPa", "reactor_pressure_pa"),
      f("Screw speed", PW.num(v("screw_speed_rad_s"), 3), "rad/s", "screw_speed_rad_s"),
    ].join("");
    const newest = Math.max(...Object.values(facts).map((x) => Date.parse(x.time)), -Infinity);
    $("feeder-fresh").textContent = Number.isFinite(newest)
      ? `newest reading ${PW.time(new Date(newest).toISOString())} UTC (${PW.age((Date.now() - newest) / 1e3)})` : "no readings yet";
  }
  let latestTile = null;
  async function loadTile() {
    const overview = await PW.api("/v1/overview");
    latestTile = overview.feeders.find((t) => t.feeder_id === feederId) || null;
    if (latestTile) {
      for (const c of ["screw_torque_nm", "reactor_pressure_pa", "screw_speed_rad_s"]) {
        const x = latestTile[c];
        if (x && typeof x === "object" && (!facts[c] || Date.parse(x.time) > Date.parse(facts[c].time))) facts[c] = x;
      }
    }
    renderFacts();
  }
  function onReading(event) {
    if (event.feeder_id !== feederId) return;
    for (const [c, value] of Object.entries(event.channels)) facts[c] = { value, time: event.time };
    renderFacts();
    document.body.dataset.lastReadingTime = event.time;
  }

  // ---- side panels ----
  function renderFeederAlarms() {
    const mine = PW.bannerAlarms().filter((a) => a.feeder_id === feederId).sort(PW.byPriorityThenTime);
    $("feeder-alarms").querySelector("tbody").innerHTML = mine.map((a) =>
      `<tr><td>${PW.prio(a.priority, a.state !== "acknowledged" && a.state !== "shelved")}</td>
        <td>${PW.esc(a.title)}<div class="muted">${PW.stateLabel(a.state)} · ${PW.time(a.changed)}</div></td></tr>`).join("") ||
      '<tr><td class="muted">No alarms: normal.</td></tr>';
  }

  async function loadProfile() {
    let p;
    try { p = await PW.api(`/v1/feeders/${feederId}/prediction`); } catch (e) {
      $("profile-info").textContent = `No prediction: ${e.message}`;
      return;
    }
    const prof = p.result.profile;
    $("profile-info").textContent = `${p.feedstock.name} at reactor pressure ${PW.kpa(p.reactor_pressure_pa, 1)} kPa · ` +
      `peak ${PW.mpa(p.result.peak_pressure_pa)} MPa at x = ${PW.num(p.result.peak_x_m, 3)} m`;
    const runs = [];
    prof.section.forEach((s, i) => {
      if (!runs.length || runs[runs.length - 1].s !== s) runs.push({ s, from: prof.x_m[i], to: prof.x_m[i] });
      else runs[runs.length - 1].to = prof.x_m[i];
    });
    const shade = (u) => {
      const ctx = u.ctx;
      ctx.save();
      runs.forEach((r, i) => {
        const x0 = u.valToPos(r.from, "x", true), x1 = u.valToPos(r.to, "x", true);
        ctx.fillStyle = i % 2 ? "rgba(150,155,160,0.10)" : "rgba(150,155,160,0.26)";
        ctx.fillRect(x0, u.bbox.top, x1 - x0, u.bbox.height);
        ctx.fillStyle = "#5b6168";
        ctx.font = `${11 * devicePixelRatio}px sans-serif`;
        ctx.fillText(r.s, x0 + 4 * devicePixelRatio, u.bbox.top + 13 * devicePixelRatio);
      });
      ctx.restore();
    };
    const width = Math.max(260, $("chart-profile").clientWidth || 300);
    new uPlot({
      width, height: 200, legend: { live: false },
      scales: { x: { time: false }, p: {}, t: {} },
      axes: [{ label: "x [m]", stroke: "#444", grid: { stroke: "#d0d3d6" } },
        { scale: "p", label: "pressure [MPa]", stroke: "#444", grid: { stroke: "#d0d3d6" }, size: 50 },
        { scale: "t", side: 1, label: "dT/dx [N·m/m]", stroke: "#444", grid: { show: false }, size: 55 }],
      series: [{ label: "x [m]" },
        line("pressure [MPa]", ACCENT, { scale: "p", width: 2 }),
        line("torque per length [N·m/m]", "#5b6168", { scale: "t", dash: [4, 3] })],
      hooks: { drawClear: [shade] },
      cursor: { drag: { x: false, y: false } },
    }, [prof.x_m, scaled(prof.pressure_pa, 1e-6), prof.torque_per_length_nm_per_m], $("chart-profile"));
  }

  async function loadFeedstock() {
    const [stocks, history] = await Promise.all([PW.api("/v1/feedstocks"), PW.api(`/v1/feeders/${feederId}/feedstock/history`)]);
    const name = (id) => (stocks.find((s) => s.id === id) || { name: `#${id}` }).name;
    const now = stocks.find((s) => s.id === feeder.feedstock_id);
    $("feedstock").innerHTML = (now
      ? `<p><b>${PW.esc(now.name)}</b><br><span class="small muted">wall friction ${PW.num(now.wall_friction_angle_deg, 1)}°,
          internal friction ${PW.num(now.internal_friction_angle_deg, 1)}° · ${PW.esc(now.source)}</span></p>` : "<p>none loaded</p>") +
      `<table class="small"><thead><tr><th>From</th><th>Feedstock</th><th>Note</th></tr></thead><tbody>${
        history.slice().reverse().slice(0, 20).map((h) => `<tr><td class="num">${PW.time(h.start, false)}</td>
          <td>${PW.esc(name(h.feedstock_id))}</td><td>${PW.esc(h.note)}</td></tr>`).join("")}</tbody></table>`;
  }

  async function loadCalibration() {
    let c = null;
    try { c = await PW.api(`/v1/feeders/${feederId}/calibration`); } catch (e) { if (e.status !== 404) throw e; }
    $("calibration").innerHTML = c
      ? `<div class="facts"><div class="fact"><div class="l">k (measured / model)</div><div class="v">${PW.num(c.k, 4)}</div></div>
         <div class="fact"><div class="l">spread</div><div class="v">${PW.num(100 * c.spread, 1)}<span class="u">%</span></div></div></div>
         <p class="small">over ${PW.time(c.start)} – ${PW.time(c.end)} UTC (${c.samples} buckets),
           in force from ${PW.time(c.effective)}, accepted by ${PW.esc(c.accepted_by)}</p>`
      : '<p class="muted">Not calibrated yet.</p>';
    $("calibration").dataset.k = c ? String(c.k) : "";
  }

  function chooseCalibrationWindow(from, to) {
    pickingWindow = false;
    $("pick-window").classList.remove("here");
    calWindow = { start: new Date(from * 1e3).toISOString(), end: new Date(to * 1e3).toISOString() };
    $("cal-window").textContent = `Window ${PW.time(calWindow.start)} – ${PW.time(calWindow.end)} UTC`;
    $("recalibrate-button").disabled = false;
  }

  function wireRecalibration() {
    if (!PW.can("admin")) return;  // the control is absent for keys that may not use it
    $("recalibrate").hidden = false;
    $("pick-window").addEventListener("click", () => {
      pickingWindow = !pickingWindow;
      $("pick-window").classList.toggle("here", pickingWindow);
      $("cal-window").textContent = pickingWindow ? "Drag across the torque trend to choose the window." : "";
    });
    $("recalibrate-button").addEventListener("click", async () => {
      try {
        const made = await PW.api(`/v1/feeders/${feederId}/calibration`, { method: "POST", body: { ...calWindow, bucket_s: 10 } });
        $("cal-window").textContent = `Recalibrated: k = ${PW.num(made.k, 4)}, spread ${PW.num(100 * made.spread, 1)} %, ` +
          `holding from ${PW.time(made.effective)} UTC (the window's end).`;
        $("recalibrate-button").disabled = true;
        await Promise.all([loadCalibration(), loadTile()]);
      } catch (e) {
        const d = e.detail;
        $("cal-window").textContent = `Refused: ${Array.isArray(d) ? d.map((x) => `${x.field}: ${x.reason}`).join("; ") : e.message}`;
      }
    });
  }

  // ---- start: the session, the feeder and the trend at once ----
  $("ranges").innerHTML = RANGES.map(([l, s]) => `<button type="button" data-s="${s}">${l}</button>`).join(" ");
  $("ranges").addEventListener("click", (e) => { const b = e.target.closest("button"); if (b) setRange(Number(b.dataset.s)); });
  $("pan-back").addEventListener("click", () => pan(-0.5));
  $("pan-fwd").addEventListener("click", () => pan(0.5));
  $("go-live").addEventListener("click", () => { const span = view.end - view.start; view = { start: nowS() - span, end: nowS(), live: true }; loadTrend(); });
  const asked = Number(new URLSearchParams(location.search).get("range_s"));  // a link's window
  const range = RANGES.some(([, s]) => s === asked) ? asked : 3600;
  view = { start: nowS() - range, end: nowS(), live: true };
  const started = PW.start("feeder");
  const feederRead = PW.api(`/v1/feeders/${feederId}`);
  const trendShown = loadTrend().catch((e) => { $("trend-info").textContent = `No trend: ${e.message}`; });
  const tileShown = loadTile().catch(console.warn);
  await started;
  feeder = await feederRead;
  document.title = `${feeder.name} · PlugWatch`;
  $("feeder-name").textContent = `Feeder ${feeder.id} · ${feeder.name}`;
  wireRecalibration();
  await Promise.all([trendShown, tileShown]);
  document.body.dataset.firstRender = String(performance.now());
  PW.bannerReady().then(renderFeederAlarms);
  await Promise.all([loadProfile(), loadFeedstock(), loadCalibration()].map((p) => p.catch(console.warn)));

  const alarmSoon = PW.debounce(async () => {
    await PW.refreshBanner();
    renderFeederAlarms();
    if (view.live) loadTrend().catch(console.warn);
  }, 200);
  PW.events([feederId], { reading: onReading, alarm: alarmSoon, reset: () => { loadTile(); alarmSoon(); } });
  let lastRefresh = Date.now();
  setInterval(() => {  // a live window moves on at its own resolution; fixed windows stay put
    const every = 1e3 * Math.min(30, Math.max(2, (trend && trend.bucket_s) || 2));
    if (view.live && Date.now() - lastRefresh >= every) { lastRefresh = Date.now(); loadTrend().catch(console.warn); }
  }, 1000);
  setInterval(() => loadTile().catch(console.warn), 10000);
  setInterval(renderFacts, 1000);
  window.addEventListener("resize", PW.debounce(() => { charts.forEach((c) => c.setSize({ width: chartWidth(), height: c.height })); loadTrend(); }, 300));
})();
