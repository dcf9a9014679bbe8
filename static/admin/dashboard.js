// Live dashboard: polls /api/admin/status.json and rebuilds the tables with textContent only.
const POLL_MS = 5000;
const COLUMNS = [
  "participant_id", "prolific_pid", "session_id", "status", "policy_order", "current_block",
  "current_maze", "current_step", "progress", "last_seen_at", "mean_rt_ms", "longest_reflex_run",
  "blur_count", "flags", "manual_exclusion",
];

function cellText(s, key) {
  if (key === "progress") return `${s.answered}/${s.total}`;
  if (key === "flags") return [...(s.pilot ? ["pilot"] : []), ...(s.flags || [])].join(", ");
  if (key === "manual_exclusion") return s.manual_exclusion ? s.manual_exclusion.reason : "";
  if (key === "mean_rt_ms") return s.mean_rt_ms == null ? "" : String(Math.round(s.mean_rt_ms));
  const v = s[key];
  return v == null ? "" : String(v);
}

function render(data) {
  const body = document.querySelector("#sessions tbody");
  const rows = data.sessions.map((s) => {
    const tr = document.createElement("tr");
    tr.dataset.session = s.session_id;
    for (const key of COLUMNS) {
      const td = document.createElement("td");
      td.textContent = cellText(s, key);
      if (key === "status") td.className = `status-${s.status}`;
      if (key === "flags") td.className = "flags";
      if (key === "manual_exclusion") td.className = "manual";
      tr.appendChild(td);
    }
    return tr;
  });
  body.replaceChildren(...rows);
  const orders = document.querySelector("#orders tbody");
  orders.replaceChildren(...data.orders.map((o) => {
    const tr = document.createElement("tr");
    for (const v of [o.order, o.in_progress, o.completed, o.abandoned, o.withdrawn, o.total]) {
      const td = document.createElement("td");
      td.textContent = String(v);
      tr.appendChild(td);
    }
    return tr;
  }));
  for (const [k, v] of Object.entries(data.totals)) {
    const el = document.querySelector(`[data-total="${k}"]`);
    if (el) el.textContent = String(v);
  }
  document.getElementById("updated").textContent = data.now;
}

async function poll() {
  try {
    const include = new URLSearchParams(window.location.search).get("include");
    const url = include === "pilot" ? "/api/admin/status.json?include=pilot" : "/api/admin/status.json";
    const resp = await fetch(url, { credentials: "same-origin" });
    if (resp.status === 401) { window.location.assign("/admin/login"); return; }
    if (resp.ok) render(await resp.json());
  } catch (_err) {
    // Offline or restarting server: keep the last table and try again at the next tick.
  }
  setTimeout(poll, POLL_MS);

// "Create pilot link": POST with the page's CSRF token, show the full link to copy.
const pilotButton = document.getElementById("pilot-create");
if (pilotButton) {
  pilotButton.addEventListener("click", async () => {
    const out = document.getElementById("pilot-link");
    out.textContent = "…";
    try {
      const resp = await fetch("/api/admin/pilot-links", {
        method: "POST",
        credentials: "same-origin",
        headers: { "X-CSRF-Token": pilotButton.dataset.csrf, Accept: "application/json" },
      });
      if (!resp.ok) throw new Error(`HTTP ${resp.status}`);
      const { url } = await resp.json();
      const link = document.createElement("a");
      link.href = url;
      link.textContent = new URL(url, window.location.origin).href;
      out.replaceChildren(link);
    } catch (err) {
      out.textContent = `Could not create a pilot link (${err.message}).`;
    }
  });
}
}

setTimeout(poll, POLL_MS);
