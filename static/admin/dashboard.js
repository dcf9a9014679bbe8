// The dashboard's live parts: every 5 s the server renders them again (/admin/live) and only the
// parts and rows that changed are swapped in; while text is selected in a changing part, that
// part waits (copying a session id is never interrupted).
import { every, refreshParts } from "./common.js";

const POLL_MS = 5000;
const live = document.getElementById("live");
const note = document.querySelector("[data-testid=live-note]");

if (live) {
  every(POLL_MS, async () => {
    const { paused } = await refreshParts(live.dataset.liveSrc, live);
    if (note) note.hidden = !paused;
  });
}

// "Create pilot link": POST with the page's CSRF token, show the full link to copy.
const pilotButton = document.getElementById("pilot-create");
if (pilotButton) {
  pilotButton.addEventListener("click", async () => {
    const out = document.getElementById("pilot-link");
    out.textContent = "…";
    try {
      const resp = await fetch(pilotButton.dataset.url || "/api/admin/pilot-links", {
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
