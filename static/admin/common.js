// Shared by the admin pages: relative local times (the exact UTC on hover), copy buttons for ids,
// and the in-place refresh that swaps in only the parts and rows that changed, so a text
// selection, a focused control or the scroll position survive a refresh.

const serverHtml = new WeakMap(); // element -> the server's HTML it was built from

const MINUTE = 60_000;
const HOUR = 60 * MINUTE;
const DAY = 24 * HOUR;
const localFormat = new Intl.DateTimeFormat(undefined, {
  year: "numeric", month: "short", day: "numeric", hour: "2-digit", minute: "2-digit",
});

export function relativeText(date, now = Date.now()) {
  const ago = now - date.getTime();
  if (ago < -MINUTE) return localFormat.format(date); // a clock ahead of ours: no "in 3 min"
  if (ago < MINUTE) return "just now";
  if (ago < HOUR) return `${Math.floor(ago / MINUTE)} min ago`;
  if (ago < DAY) return `${Math.floor(ago / HOUR)} h ago`;
  return localFormat.format(date);
}

// <time datetime="ISO"> -> "3 min ago" (local time once older than a day); the title keeps the
// exact UTC time the server wrote. Text is only written when it changes (a selection inside
// a time element survives).
export function formatTimes(root = document) {
  const now = Date.now();
  for (const el of root.querySelectorAll("time[datetime]")) {
    const date = new Date(el.getAttribute("datetime"));
    if (Number.isNaN(date.getTime())) continue;
    const text = relativeText(date, now);
    if (el.textContent !== text) el.textContent = text;
    if (!el.dataset.local) {
      el.dataset.local = "1";
      el.title = `${el.title} · local ${localFormat.format(date)}`;
    }
  }
}

async function copyText(text) {
  if (navigator.clipboard && window.isSecureContext) {
    await navigator.clipboard.writeText(text);
    return;
  }
  const area = document.createElement("textarea");
  area.value = text;
  area.setAttribute("readonly", "");
  area.className = "offscreen";
  document.body.appendChild(area);
  area.select();
  document.execCommand("copy");
  area.remove();
}

document.addEventListener("click", async (event) => {
  const button = event.target.closest("button.copy[data-copy]");
  if (!button) return;
  const label = button.textContent;
  try {
    await copyText(button.dataset.copy);
    button.textContent = "copied";
    button.dataset.copied = button.dataset.copy;
  } catch (err) {
    button.textContent = "copy failed";
  }
  setTimeout(() => { button.textContent = label; }, 1500);
});

function remember(root) {
  for (const part of root.querySelectorAll("[data-part]")) {
    serverHtml.set(part, part.outerHTML);
    for (const row of part.children) if (row.dataset.key !== undefined) serverHtml.set(row, row.outerHTML);
  }
}

export function selectionTouches(el) {
  const sel = window.getSelection();
  return Boolean(sel && !sel.isCollapsed && sel.rangeCount && sel.containsNode(el, true));
}

// Brings one part up to date with its new server HTML; false when it had to wait because the
// user's text selection is in something that changed.
function patchPart(current, incoming) {
  const keyed = [...incoming.children].every((c) => c.dataset.key !== undefined) && incoming.children.length > 0;
  if (!keyed) {
    if (serverHtml.get(current) === incoming.outerHTML) return true;
    if (selectionTouches(current)) return false;
    serverHtml.set(incoming, incoming.outerHTML);
    current.replaceWith(incoming);
    formatTimes(incoming);
    return true;
  }
  const rows = [...current.children];
  const next = [...incoming.children];
  const sameKeys = rows.length === next.length && rows.every((r, i) => r.dataset.key === next[i].dataset.key);
  const changed = next.map((n, i) => !sameKeys || serverHtml.get(rows[i]) !== n.outerHTML);
  if (!changed.some(Boolean)) return true;
  const touched = sameKeys ? rows.filter((r, i) => changed[i]) : [current];
  if (touched.some(selectionTouches)) return false;
  const html = next.map((n) => n.outerHTML);
  if (sameKeys) {
    next.forEach((n, i) => {
      if (!changed[i]) return;
      serverHtml.set(n, html[i]);
      rows[i].replaceWith(n);
      formatTimes(n);
    });
  } else {
    const byKey = new Map(rows.map((r) => [r.dataset.key, r]));
    const kept = next.map((n, i) => {
      const old = byKey.get(n.dataset.key);
      if (old && serverHtml.get(old) === html[i]) return old;
      serverHtml.set(n, html[i]);
      formatTimes(n);
      return n;
    });
    current.replaceChildren(...kept);
  }
  return true;
}

// Fetches url (an HTML fragment of [data-part] elements) and patches the page's parts of the same
// names. Returns {ok, paused}; a login page (the session expired) sends the browser to it.
export async function refreshParts(url, root = document) {
  const resp = await fetch(url, { credentials: "same-origin", headers: { Accept: "text/html" } });
  if (resp.redirected && new URL(resp.url).pathname === "/admin/login") {
    window.location.assign("/admin/login");
    return { ok: false, paused: false };
  }
  if (!resp.ok) throw new Error(`the server answered ${resp.status}`);
  const doc = new DOMParser().parseFromString(await resp.text(), "text/html");
  let paused = false;
  for (const incoming of doc.querySelectorAll("[data-part]")) {
    const current = root.querySelector(`[data-part="${CSS.escape(incoming.dataset.part)}"]`);
    if (!current) continue;
    const node = document.importNode(incoming, true);
    if (!patchPart(current, node)) paused = true;
  }
  return { ok: true, paused };
}

// Polls refresh() every `ms` while the page is visible; never two requests at once.
export function every(ms, refresh) {
  let timer = null;
  const tick = async () => {
    timer = null;
    if (!document.hidden) {
      try { await refresh(); } catch (_err) { /* offline or restarting: next tick */ }
    }
    timer = setTimeout(tick, ms);
  };
  timer = setTimeout(tick, ms);
  document.addEventListener("visibilitychange", () => {
    if (!document.hidden && timer !== null) { clearTimeout(timer); tick(); }
  });
}

remember(document);
formatTimes(document);
setInterval(() => formatTimes(document), 30_000);
