/* Alarm summary: annunciated alarms (acknowledge, shelve), the shelved and out-of-service
   lists (unshelve), the EEMUA 191 KPIs and the journal (filters, paging, CSV). */
"use strict";
(async () => {
  const $ = (id) => document.getElementById(id);
  const SHELVE_FOR = [["900", "15 min"], ["3600", "1 h"], ["14400", "4 h"], ["28800", "8 h (a shift)"],
    ["86400", "24 h"], ["604800", "7 days"], ["one_shot", "until it next returns to normal"]];
  const alarmPath = (a) => `/v1/alarms/${a.feeder_id}/${encodeURIComponent(a.rule)}`;
  const knownRules = new Set();
  let alarms = [];

  function valueCell(v) {
    if (v === null || v === undefined) return "—";
    if (Math.abs(v) >= 1e5) return `${PW.num(v / 1e6, 2)} M`;  // pascals: the message has the unit
    return PW.num(v, Math.abs(v) < 10 ? 3 : 0);
  }

  function actionButtons(a) {
    const buttons = [];
    if (PW.can("operate")) {
      if (a.state === "unacknowledged" || a.state === "rtn_unacknowledged") {
        buttons.push(`<button type="button" data-act="ack">Acknowledge</button>`);
      }
      buttons.push(`<button type="button" data-act="shelve">Shelve</button>`);
    }
    return buttons.join(" ");
  }

  function renderActive() {
    const rows = alarms.filter((a) => PW.ANNUNCIATED.includes(a.state)).sort(PW.byPriorityThenTime);
    $("active").querySelector("tbody").innerHTML = rows.map((a) => `
      <tr class="${a.state === "acknowledged" ? "ack" : a.state === "rtn_unacknowledged" ? "rtn_unack" : "unack"}"
          data-feeder-id="${a.feeder_id}" data-rule="${PW.esc(a.rule)}" data-state="${a.state}">
        <td>${PW.prio(a.priority, a.state !== "acknowledged")}</td>
        <td>${PW.stateLabel(a.state)}</td><td class="num">${PW.time(a.changed)}</td>
        <td><a href="/feeders/${a.feeder_id}">${a.feeder_id}</a></td>
        <td title="${PW.esc(a.rule)}">${PW.esc(a.title)}</td><td>${PW.esc(a.message)}</td>
        <td class="num">${valueCell(a.value)}</td><td class="num">${valueCell(a.limit)}</td>
        <td style="white-space:nowrap">${actionButtons(a)}</td></tr>`).join("");
    $("active-empty").hidden = rows.length > 0;
  }

  function renderShelved() {
    const shelved = alarms.filter((a) => a.state === "shelved").sort(PW.byPriorityThenTime);
    $("shelved").querySelector("tbody").innerHTML = shelved.map((a) => `
      <tr data-feeder-id="${a.feeder_id}" data-rule="${PW.esc(a.rule)}">
        <td>${PW.prio(a.priority)}</td><td>${a.feeder_id}</td><td>${PW.esc(a.title)}</td>
        <td class="num">${a.shelve_one_shot ? "returns to normal" : PW.time(a.shelved_until)}</td>
        <td>${PW.esc(a.shelved_by)}</td><td>${PW.esc(a.shelve_reason)}</td>
        <td>${PW.can("operate") ? '<button type="button" data-act="unshelve">Unshelve</button>' : ""}</td></tr>`).join("");
    $("shelved-empty").hidden = shelved.length > 0;
    const oos = alarms.filter((a) => a.out_of_service || a.state === "out_of_service");
    $("oos").querySelector("tbody").innerHTML = oos.map((a) => `
      <tr><td>${PW.prio(a.priority)}</td><td>${a.feeder_id}</td><td>${PW.esc(a.title)}</td>
        <td class="num">${PW.time(a.changed)}</td><td>${PW.esc(a.message)}</td></tr>`).join("");
    $("oos-empty").hidden = oos.length > 0;
  }

  async function loadAlarms() {
    alarms = await PW.api("/v1/alarms");
    alarms.forEach((a) => knownRules.add(a.rule));
    PW.renderBanner(alarms);
    renderActive();
    renderShelved();
    document.body.dataset.alarmsLoaded = String(Date.now());
  }

  async function loadKpis() {
    const k = await PW.api("/v1/alarms/kpis");
    const tile = (v, l) => `<div class="kpi"><div class="v">${v}</div><div class="l">${l}</div></div>`;
    $("kpis").innerHTML = [
      tile(PW.num(k.alarms_per_10_min, 2), "alarms / 10 min (mean; EEMUA target ≤ 1)"),
      tile(PW.num(k.peak_per_10_min), "peak alarms in 10 min (target < 10)"),
      tile(PW.num(k.flood_intervals), `flood intervals (> ${k.flood_threshold_per_10_min} / 10 min)`),
      tile(PW.num(k.standing_alarms), "standing alarms now"),
      tile(PW.num(k.activations), "activations, 24 h"),
    ].join("");
    $("kpi-top").querySelector("tbody").innerHTML = k.top.map((t) =>
      `<tr><td>feeder ${t.feeder_id} · ${PW.esc(t.rule)}</td><td class="num">${t.activations}</td>
        <td>${t.chattering ? "<b>chattering</b>" : ""}</td></tr>`).join("") ||
      '<tr><td colspan="3" class="muted">none</td></tr>';
  }

  // ---- operator actions ----
  async function act(kind, alarm) {
    const title = `${alarm.title} on feeder ${alarm.feeder_id}`;
    if (kind === "ack") {
      const form = await PW.ask(`Acknowledge: ${title}`,
        `<label>Comment (optional)<textarea name="comment" rows="3" maxlength="2000"></textarea></label>`, "Acknowledge");
      if (!form) return;
      await PW.api(`${alarmPath(alarm)}/acknowledge`, { method: "POST", body: { comment: form.comment } });
    } else if (kind === "shelve") {
      const form = await PW.ask(`Shelve: ${title}`,
        `<label>For<select name="duration">${SHELVE_FOR.map(([v, l]) =>
          `<option value="${v}"${v === "3600" ? " selected" : ""}>${l}</option>`).join("")}</select></label>
         <label>Reason (required)<textarea name="reason" rows="3" required maxlength="2000"></textarea></label>`, "Shelve");
      if (!form) return;
      const body = form.duration === "one_shot"
        ? { reason: form.reason, one_shot: true } : { reason: form.reason, duration_s: Number(form.duration) };
      await PW.api(`${alarmPath(alarm)}/shelve`, { method: "POST", body });
    } else if (kind === "unshelve") {
      await PW.api(`${alarmPath(alarm)}/unshelve`, { method: "POST", body: { reason: "" } });
    }
    await Promise.all([loadAlarms(), loadJournal(currentCursor)]);
  }

  document.addEventListener("click", (event) => {
    const button = event.target.closest("button[data-act]");
    if (!button) return;
    const row = button.closest("tr");
    const alarm = alarms.find((a) => String(a.feeder_id) === row.dataset.feederId && a.rule === row.dataset.rule);
    if (alarm) act(button.dataset.act, alarm).catch((e) => alert(`Refused: ${e.message}`));
  });

  // ---- journal ----
  let cursors = [];   // cursors of the pages before this one
  let currentCursor = null;
  let nextCursor = null;

  function journalQuery(cursor, limit) {
    const form = new FormData($("journal-filters"));
    const q = new URLSearchParams();
    for (const name of ["feeder_id", "rule", "priority"]) if (form.get(name)) q.set(name, form.get(name));
    for (const name of ["start", "end"]) if (form.get(name)) q.set(name, `${form.get(name)}${form.get(name).length === 16 ? ":00" : ""}Z`);
    q.set("limit", limit || form.get("limit") || "100");
    if (cursor) q.set("cursor", cursor);
    return q;
  }

  function journalRow(e) {
    return `<tr data-event="${PW.esc(e.event)}" data-rule="${PW.esc(e.rule)}">
      <td class="num">${PW.time(e.time)}</td><td>${PW.prio(e.priority)}</td><td>${e.feeder_id}</td>
      <td>${PW.esc(e.rule)}</td><td>${PW.esc(e.event)}</td><td>${PW.stateLabel(e.state)}</td>
      <td>${PW.esc(e.actor)}</td><td>${PW.esc(e.message)}</td>
      <td class="num">${valueCell(e.value)}</td><td class="num">${valueCell(e.limit)}</td></tr>`;
  }

  async function loadJournal(cursor) {
    const response = await PW.api(`/v1/alarms/journal?${journalQuery(cursor)}`, { raw: true });
    if (!response.ok) {
      const detail = (await response.json()).detail;
      $("journal-page").textContent = `Refused: ${Array.isArray(detail) ? detail.map((d) => `${d.field}: ${d.reason}`).join("; ") : detail}`;
      return;
    }
    const entries = await response.json();
    currentCursor = cursor;
    nextCursor = response.headers.get("X-Next-Cursor");
    entries.forEach((e) => knownRules.add(e.rule));
    $("rules").innerHTML = [...knownRules].sort().map((r) => `<option value="${PW.esc(r)}">`).join("");
    $("journal").querySelector("tbody").innerHTML = entries.slice().reverse().map(journalRow).join("") ||
      '<tr><td colspan="10" class="muted">No entries in this window.</td></tr>';
    $("journal-page").textContent = `Page ${cursors.length + 1} · ${entries.length} entries, newest first` +
      `${nextCursor ? " · more on the next page" : ""}`;
    $("journal-next").disabled = !nextCursor;
    $("journal-first").disabled = cursors.length === 0;
    document.body.dataset.journalLoaded = String(Date.now());
  }

  $("journal-filters").addEventListener("submit", (event) => {
    event.preventDefault();
    cursors = [];
    loadJournal(null).catch(console.warn);
  });
  $("journal-next").addEventListener("click", () => {
    if (!nextCursor) return;
    cursors.push(currentCursor);
    loadJournal(nextCursor).catch(console.warn);
  });
  $("journal-first").addEventListener("click", () => { cursors = []; loadJournal(null).catch(console.warn); });
  $("journal-csv").addEventListener("click", async () => {
    const rows = [["time", "recorded", "feeder_id", "rule", "category", "priority", "event", "state",
      "actor", "message", "value", "limit"]];
    let cursor = null;
    do {  // every page of the filtered window, 10,000 entries a call, at most 100,000
      const response = await PW.api(`/v1/alarms/journal?${journalQuery(cursor, "10000")}`, { raw: true });
      if (!response.ok) { alert("Export refused"); return; }
      for (const e of await response.json()) {
        rows.push([e.time, e.recorded, e.feeder_id, e.rule, e.category, e.priority, e.event, e.state,
          e.actor, e.message, e.value, e.limit]);
      }
      cursor = response.headers.get("X-Next-Cursor");
    } while (cursor && rows.length < 100000);
    PW.csvDownload("plugwatch-alarm-journal.csv", rows);
  });

  const [, feeders] = await Promise.all([PW.start("alarms"), PW.api("/v1/feeders")]);
  $("f-feeder").innerHTML += feeders.map((f) => `<option value="${f.id}">${f.id} · ${PW.esc(f.name)}</option>`).join("");
  await Promise.all([loadAlarms(), loadJournal(null), loadKpis()]);
  const reloadSoon = PW.debounce(() => {
    loadAlarms().catch(console.warn);
    if (cursors.length === 0) loadJournal(null).catch(console.warn);
  }, 200);
  PW.events([], { alarm: reloadSoon, reset: reloadSoon });
  setInterval(() => loadKpis().catch(console.warn), 60000);
})();
