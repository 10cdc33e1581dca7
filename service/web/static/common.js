/* PlugWatch control room: what every page shares. The session (cookie + CSRF token), calls to
   the /v1 API, the header and the alarm banner, the one event stream per page, formatting. */
"use strict";

const PW = (() => {
  const PRIORITIES = ["critical", "high", "medium", "low"];
  const PRIORITY_NUMBER = { critical: 1, high: 2, medium: 3, low: 4 };
  const ANNUNCIATED = ["unacknowledged", "acknowledged", "rtn_unacknowledged"];
  const IMPLIED = {
    read: ["read"], operate: ["operate", "read"], ingest: ["ingest"],
    admin: ["read", "operate", "ingest", "admin"],
  };
  let session = null;
  let bannerReady = Promise.resolve();

  class ApiError extends Error {
    constructor(status, detail) {
      super(typeof detail === "string" ? detail : JSON.stringify(detail));
      this.status = status;
      this.detail = detail;
    }
  }

  function toSignIn() {
    const next = encodeURIComponent(location.pathname + location.search);
    location.replace(`/signin?next=${next}`);
  }

  /** A /v1 call with the session cookie; state changes carry the CSRF token. */
  async function api(path, { method = "GET", body, raw = false } = {}) {
    const headers = { Accept: "application/json" };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    if (method !== "GET" && session) headers["X-CSRF-Token"] = session.csrf_token;
    const response = await fetch(path, {
      method, headers, credentials: "same-origin",
      body: body === undefined ? undefined : JSON.stringify(body),
    });
    if (response.status === 401 && session) { toSignIn(); throw new ApiError(401, "signed out"); }
    if (raw) return response;
    if (!response.ok) {
      let detail = response.statusText;
      try { detail = (await response.json()).detail; } catch (_) { /* not JSON */ }
      throw new ApiError(response.status, detail);
    }
    return response.status === 204 ? null : response.json();
  }

  function can(scope) {
    return !!session && (IMPLIED[session.scope] || []).includes(scope);
  }

  // ---- formatting ----
  const esc = (text) => String(text ?? "").replace(/[&<>"']/g,
    (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
  function num(value, digits = 0) {
    if (value === null || value === undefined || Number.isNaN(value)) return "—";
    return Number(value).toLocaleString("en-GB", {
      minimumFractionDigits: digits, maximumFractionDigits: digits });
  }
  const kpa = (pa, digits = 0) => (pa === null || pa === undefined ? "—" : num(pa / 1e3, digits));
  const mpa = (pa, digits = 2) => (pa === null || pa === undefined ? "—" : num(pa / 1e6, digits));
  function time(iso, seconds = true) {
    if (!iso) return "—";
    const d = new Date(iso);
    const pad = (n) => String(n).padStart(2, "0");
    const day = `${d.getUTCFullYear()}-${pad(d.getUTCMonth() + 1)}-${pad(d.getUTCDate())}`;
    const clock = `${pad(d.getUTCHours())}:${pad(d.getUTCMinutes())}` +
      (seconds ? `:${pad(d.getUTCSeconds())}` : "");
    return `${day} ${clock}`;
  }
  function age(seconds) {
    if (seconds === null || seconds === undefined) return "no data";
    if (seconds < 90) return `${Math.max(0, Math.round(seconds))} s ago`;
    if (seconds < 5400) return `${Math.round(seconds / 60)} min ago`;
    if (seconds < 172800) return `${Math.round(seconds / 3600)} h ago`;
    return `${Math.round(seconds / 86400)} d ago`;
  }
  function prio(priority, unacknowledged = false) {
    const n = PRIORITY_NUMBER[priority];
    if (!n) return "";
    return `<span class="prio ${priority}${unacknowledged ? " unack" : ""}" ` +
      `title="priority ${n}: ${priority}" aria-label="priority ${n} ${priority}">${n}</span>`;
  }
  const stateLabel = (state) => ({
    unacknowledged: "Unack", acknowledged: "Ack", rtn_unacknowledged: "RTN unack",
    shelved: "Shelved", suppressed: "Suppressed", out_of_service: "Out of service",
    normal: "Normal" }[state] || esc(state));
  /** Annunciated alarms first by priority, then newest first. */
  function byPriorityThenTime(a, b) {
    const rank = PRIORITY_NUMBER[a.priority] - PRIORITY_NUMBER[b.priority];
    if (rank) return rank;
    return Date.parse(b.changed || b.active_since || 0) - Date.parse(a.changed || a.active_since || 0);
  }
  function debounce(fn, ms) {
    let timer = null;
    return () => { clearTimeout(timer); timer = setTimeout(fn, ms); };
  }

  // ---- header and banner ----
  function renderHeader(here) {
    const header = document.createElement("header");
    header.className = "top";
    const link = (href, label, key) =>
      `<a href="${href}"${key === here ? ' class="here"' : ""}>${label}</a>`;
    header.innerHTML = `<span class="brand">PLUGWATCH</span>
      <nav>${link("/", "Plant overview", "overview")}${link("/alarms", "Alarm summary", "alarms")}</nav>
      <span class="who"><span class="clock" id="clock"></span> UTC &nbsp;·&nbsp;
        signed in as <b>${esc(session.key_name)}</b> (${esc(session.scope)})
        <button id="signout" type="button">Sign out</button></span>`;
    const banner = document.createElement("div");
    banner.id = "banner";
    banner.setAttribute("role", "status");
    banner.innerHTML = `<span class="counts" id="banner-counts"></span>
      <span class="state-counts" id="banner-states"></span>
      <span class="newest none" id="banner-newest">No unacknowledged alarms</span>
      <span class="live" id="banner-live">connecting</span>
      <a class="summary" href="/alarms">Alarm summary ›</a>`;
    document.body.prepend(header, banner);
    document.getElementById("signout").addEventListener("click", signOut);
    const tick = () => {
      document.getElementById("clock").textContent = time(new Date().toISOString()).slice(11);
    };
    tick();
    setInterval(tick, 1000);
  }

  let bannerAlarms = [];
  function renderBanner(alarms) {
    bannerAlarms = alarms;
    const annunciated = alarms.filter((a) => ANNUNCIATED.includes(a.state));
    const counts = document.getElementById("banner-counts");
    counts.innerHTML = PRIORITIES.map((p) => {
      const n = annunciated.filter((a) => a.priority === p).length;
      return `<span class="count${n ? "" : " zero"}" data-priority="${p}">` +
        `${n ? prio(p) : `<span class="prio" style="border:1px solid #999">${PRIORITY_NUMBER[p]}</span>`}` +
        `<b>${n}</b></span>`;
    }).join("");
    const unack = annunciated.filter((a) => a.state !== "acknowledged");
    const shelved = alarms.filter((a) => a.state === "shelved").length;
    document.getElementById("banner-states").textContent =
      `${unack.length} unack · ${annunciated.length - unack.length} ack · ${shelved} shelved`;
    const newest = document.getElementById("banner-newest");
    const latest = unack.slice().sort((a, b) =>
      Date.parse(b.changed || 0) - Date.parse(a.changed || 0))[0];
    newest.classList.toggle("none", !latest);
    newest.dataset.rule = latest ? latest.rule : "";
    newest.dataset.feederId = latest ? String(latest.feeder_id) : "";
    newest.innerHTML = latest
      ? `${prio(latest.priority, true)} <b>${esc(time(latest.changed))}</b> feeder ${latest.feeder_id} ` +
        `· ${esc(latest.title)} · ${esc(latest.message)}`
      : "No unacknowledged alarms";
    document.getElementById("banner").dataset.abnormal = annunciated.length ? "true" : "false";
  }

  async function refreshBanner() {
    try { renderBanner(await api("/v1/alarms")); } catch (error) { console.warn(error); }
  }

  function setLive(up) {
    const live = document.getElementById("banner-live");
    if (!live) return;
    live.textContent = up ? "● live" : "○ reconnecting";
    live.classList.toggle("down", !up);
  }

  // ---- the event stream: one per page ----
  /** Open the page's one stream; handlers: reading(data), alarm(entry), reset(). The browser
      resends Last-Event-ID on reconnect, so the server replays what was missed. */
  function events(feederIds, handlers) {
    const query = (feederIds || []).map((id) => `feeder_id=${encodeURIComponent(id)}`).join("&");
    const url = `/v1/events${query ? `?${query}` : ""}`;
    const bannerSoon = debounce(refreshBanner, 200);
    let source = null;
    const open = () => {
      source = new EventSource(url, { withCredentials: true });
      source.onopen = () => setLive(true);
      source.addEventListener("reading", (e) => handlers.reading && handlers.reading(JSON.parse(e.data)));
      source.addEventListener("alarm", (e) => {
        bannerSoon();
        if (handlers.alarm) handlers.alarm(JSON.parse(e.data));
      });
      source.addEventListener("reset", () => { refreshBanner(); if (handlers.reset) handlers.reset(); });
      source.onerror = async () => {
        setLive(false);
        if (source.readyState === EventSource.CLOSED) {  // refused (not a dropped line): why?
          try { await api("/v1/session"); } catch (_) { return; }
          setTimeout(open, 2000);
        }
      };
    };
    open();
    return { close: () => source && source.close() };
  }

  async function signOut() {
    try { await api("/v1/session", { method: "DELETE" }); } catch (_) { /* gone already */ }
    session = null;
    location.replace("/signin");
  }

  /** Every page but sign-in starts here: the session or the sign-in page, then the header. */
  async function start(here) {
    const response = await fetch("/v1/session", { credentials: "same-origin" });
    if (!response.ok) { toSignIn(); throw new ApiError(401, "no session"); }
    session = await response.json();
    document.body.dataset.scope = session.scope;
    renderHeader(here);
    bannerReady = refreshBanner();  // not awaited: the page's own data loads meanwhile
    setInterval(refreshBanner, 30000);  // shelve expiries and the like between events
    return session;
  }

  /** A modal form; resolves to its values, or null when cancelled. */
  function ask(title, fields, submitLabel) {
    return new Promise((resolve) => {
      const dialog = document.createElement("dialog");
      dialog.innerHTML = `<form method="dialog"><h2>${esc(title)}</h2>${fields}
        <div class="actions"><button value="cancel" formnovalidate type="submit">Cancel</button>
        <button class="primary" value="ok" type="submit">${esc(submitLabel)}</button></div></form>`;
      document.body.append(dialog);
      const form = dialog.querySelector("form");
      dialog.addEventListener("close", () => {
        const values = dialog.returnValue === "ok" ? Object.fromEntries(new FormData(form)) : null;
        dialog.remove();
        resolve(values);
      });
      dialog.showModal();
    });
  }

  function csvDownload(filename, rows) {
    const cell = (v) => {
      const s = v === null || v === undefined ? "" : String(v);
      return /[",\n]/.test(s) ? `"${s.replace(/"/g, '""')}"` : s;
    };
    const text = rows.map((r) => r.map(cell).join(",")).join("\n") + "\n";
    const a = document.createElement("a");
    a.href = URL.createObjectURL(new Blob([text], { type: "text/csv" }));
    a.download = filename;
    document.body.append(a);
    a.click();
    setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 1000);
  }

  return {
    PRIORITIES, PRIORITY_NUMBER, ANNUNCIATED, ApiError, api, can, start, events, refreshBanner,
    renderBanner, bannerAlarms: () => bannerAlarms, esc, num, kpa, mpa, time, age, prio,
    stateLabel, byPriorityThenTime, debounce, ask, csvDownload,
    session: () => session, bannerReady: () => bannerReady,
  };
})();
