// The sessions list: the URL holds the filters, sort and page; changing them, following a sort or
// page link, going back or forward, and the refresh every 10 s all swap in the table body, the
// counts and the pager from /admin/sessions/rows, never the whole page.
import { every, refreshParts } from "./common.js";

const REFRESH_MS = 10_000;
const form = document.getElementById("filters");
const list = document.getElementById("list");
const note = document.querySelector("[data-testid=live-note]");
const DEFAULTS = { pilot: "exclude", sort: "started_at", dir: "desc", page: "1", per_page: "50" };

function stateFromForm(overrides = {}) {
  const params = new URLSearchParams();
  for (const [k, v] of new FormData(form)) {
    if (v !== "" && DEFAULTS[k] !== v) params.set(k, String(v));
  }
  for (const [k, v] of Object.entries(overrides)) {
    if (v === null || DEFAULTS[k] === String(v)) params.delete(k);
    else params.set(k, String(v));
  }
  return params;
}

function syncForm(params) {
  for (const el of form.elements) {
    if (!el.name) continue;
    const v = params.get(el.name) ?? DEFAULTS[el.name] ?? "";
    if (el.value !== v) el.value = v;
  }
}

async function load(params, { push = false } = {}) {
  const query = params.toString();
  const url = `${window.location.pathname}${query ? `?${query}` : ""}`;
  if (push) window.history.pushState(null, "", url);
  const errorBox = document.querySelector("[data-part=error]");
  try {
    const { paused } = await refreshParts(`${list.dataset.rowsSrc}${query ? `?${query}` : ""}`, document);
    if (note) note.hidden = !paused;
  } catch (err) {
    if (errorBox) {
      errorBox.textContent = `Could not refresh the list (${err.message}); showing the last one.`;
      errorBox.hidden = false;
    }
  }
}

if (form && list) {
  form.addEventListener("change", (event) => {
    if (event.target.name === "q") return; // typed text: applied on Enter / Apply
    load(stateFromForm({ page: null }), { push: true });
  });
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    load(stateFromForm({ page: null }), { push: true });
  });
  document.addEventListener("click", (event) => {
    const link = event.target.closest("#list a[data-sort], #list a[data-page]");
    if (!link || event.ctrlKey || event.metaKey || event.shiftKey) return;
    event.preventDefault();
    const params = new URLSearchParams(new URL(link.href).search);
    syncForm(params);
    load(params, { push: true });
  });
  window.addEventListener("popstate", () => {
    const params = new URLSearchParams(window.location.search);
    syncForm(params);
    load(params);
  });
  every(REFRESH_MS, () => load(new URLSearchParams(window.location.search)));
}
