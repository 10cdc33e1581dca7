/* Sign-in: the key goes to POST /v1/session once; the answer sets the HttpOnly cookie. */
"use strict";
(() => {
  const form = document.getElementById("signin-form");
  const error = document.getElementById("signin-error");
  const next = () => {
    const wanted = new URLSearchParams(location.search).get("next") || "/";
    const safe = wanted.startsWith("/") && !wanted.startsWith("//") && !wanted.startsWith("/signin");
    return safe ? wanted : "/";
  };
  fetch("/v1/session", { credentials: "same-origin" }).then((r) => {  // signed in already
    if (r.ok) location.replace(next());
  });
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    error.hidden = true;
    const key = document.getElementById("api-key").value.trim();
    const response = await fetch("/v1/session", {
      method: "POST", credentials: "same-origin",
      headers: { "Content-Type": "application/json", Accept: "application/json" },
      body: JSON.stringify({ api_key: key }),
    });
    if (response.status === 201) { location.replace(next()); return; }
    let reason = `refused (${response.status})`;
    try {
      const detail = (await response.json()).detail;
      reason = Array.isArray(detail) ? detail.map((d) => d.reason).join("; ") : String(detail);
    } catch (_) { /* not JSON */ }
    error.textContent = `Sign-in refused: ${reason}`;
    error.hidden = false;
  });
})();
