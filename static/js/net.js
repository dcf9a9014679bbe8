// The outbox: every response is queued in localStorage, POSTed at once and retried in order until
// the server acknowledges it. Never touches the DOM: the page learns about "saving…" through
// onChange(). See docs/api.md for the idempotency rules that make retries safe.

const STORAGE_PREFIX = "pl_outbox:";
const BACKOFF_FIRST_MS = 500;
const BACKOFF_CAP_MS = 8000;
const REQUEST_TIMEOUT_MS = 15000;

// Status codes after which retrying the same bytes cannot succeed. 409 is the server telling us
// another payload is stored under this key (it keeps ours in submission_conflicts); 400/413/422 are
// client bugs. Everything else (network errors, 401, 408, 429, 5xx) is retried.
const FINAL_REFUSALS = new Set([400, 409, 413, 422]);

// A study served under /s/{slug}/ has its API under /s/{slug}/api/…: every URL the page asks for
// ("/api/…", also the outbox's stored ones) is taken relative to that prefix.
let apiBase = "";

export function setApiBase(base) {
  apiBase = base || "";
}

function apiUrl(url) {
  return url.startsWith("/api/") ? apiBase + url : url;
}

export function newClientId() {
  if (typeof crypto.randomUUID === "function") return crypto.randomUUID();
  // RFC 4122 version 4 from getRandomValues (browsers without randomUUID, or plain http).
  const b = crypto.getRandomValues(new Uint8Array(16));
  b[6] = (b[6] & 0x0f) | 0x40;
  b[8] = (b[8] & 0x3f) | 0x80;
  const hex = [...b].map((x) => x.toString(16).padStart(2, "0")).join("");
  return `${hex.slice(0, 8)}-${hex.slice(8, 12)}-${hex.slice(12, 16)}-${hex.slice(16, 20)}-${hex.slice(20)}`;
}

export async function getJson(url) {
  const response = await fetch(apiUrl(url), {
    credentials: "same-origin",
    headers: { Accept: "application/json" },
    cache: "no-store",
  });
  if (!response.ok) {
    const error = new Error(`GET ${url} answered ${response.status}`);
    error.status = response.status;
    throw error;
  }
  return response.json();
}

export async function postJson(url, body) {
  const controller = new AbortController();
  const timer = setTimeout(() => controller.abort(), REQUEST_TIMEOUT_MS);
  try {
    const response = await fetch(apiUrl(url), {
      method: "POST",
      credentials: "same-origin",
      headers: { "Content-Type": "application/json", Accept: "application/json" },
      body: JSON.stringify(body),
      cache: "no-store",
      signal: controller.signal,
    });
    let data = null;
    try {
      data = await response.json();
    } catch {
      data = null;
    }
    return { status: response.status, ok: response.ok, data };
  } finally {
    clearTimeout(timer);
  }
}

export class Outbox {
  // storageKey is per session so that a new session never replays another's responses.
  constructor(sessionId, { storage = window.localStorage, log = console } = {}) {
    this.storageKey = STORAGE_PREFIX + sessionId;
    this.storage = storage;
    this.log = log;
    this.items = this.#load();
    this.listeners = new Set();
    this.drainWaiters = [];
    this.sending = false;
    this.retryTimer = null;
    this.failures = 0;
    this.refused = []; // {item, status, data}: dropped after a final refusal, kept for inspection
    this.stopped = false;
    this.acknowledged = 0;
    this.ackWaiters = new Map(); // client_id -> [{resolve, reject}]
  }

  // Resolves with the server's acknowledgement of the queued item `clientId` (for a prediction,
  // it carries the robot's move); rejects if the server refuses it for good. Works for items
  // loaded back from localStorage after a reload too.
  acked(clientId) {
    return new Promise((resolve, reject) => {
      const list = this.ackWaiters.get(clientId) ?? [];
      list.push({ resolve, reject });
      this.ackWaiters.set(clientId, list);
    });
  }

  #settle(item, ok, data) {
    const list = this.ackWaiters.get(item.body.client_id);
    if (!list) return;
    this.ackWaiters.delete(item.body.client_id);
    for (const waiter of list) {
      if (ok) waiter.resolve(data);
      else waiter.reject(Object.assign(new Error("refused"), { data }));
    }
  }

  get pending() {
    return this.items.length;
  }

  // Items still waiting, for the resume rule of docs/api.md ("not in the local outbox").
  pendingBodies(url) {
    return this.items.filter((item) => item.url === url).map((item) => item.body);
  }

  onChange(listener) {
    this.listeners.add(listener);
    listener(this.state());
    return () => this.listeners.delete(listener);
  }

  state() {
    return {
      pending: this.items.length,
      failures: this.failures,
      refused: this.refused.length,
      stopped: this.stopped,
    };
  }

  // Queue a write; body must carry its client_id. Persisted before the first attempt.
  enqueue(url, body) {
    if (!body.client_id) throw new Error("outbox: body without client_id");
    this.items.push({ url, body, queued_at: Date.now() });
    this.#save();
    this.#notify();
    this.kick();
    return body.client_id;
  }

  // Resolves once the queue is empty (immediately if it is).
  drained() {
    if (this.items.length === 0) return Promise.resolve();
    return new Promise((resolve) => this.drainWaiters.push(resolve));
  }

  // Retry now (e.g. on the window's "online" event) instead of waiting for the backoff.
  kick() {
    if (this.retryTimer !== null) {
      clearTimeout(this.retryTimer);
      this.retryTimer = null;
    }
    if (!this.sending) this.#pump();
  }

  async #pump() {
    if (this.sending || this.stopped) return;
    this.sending = true;
    try {
      while (this.items.length > 0 && !this.stopped) {
        const item = this.items[0];
        let result;
        try {
          result = await postJson(item.url, item.body);
        } catch (error) {
          result = { status: 0, ok: false, data: String(error) };
        }
        if (result.ok) {
          this.failures = 0;
          this.acknowledged += 1;
          this.#drop(item);
          this.#settle(item, true, result.data);
          continue;
        }
        if (FINAL_REFUSALS.has(result.status)) {
          this.log.warn("outbox: refused", result.status, item.url, item.body, result.data);
          this.refused.push({ item, status: result.status, data: result.data });
          this.failures = 0;
          this.#drop(item);
          this.#settle(item, false, { status: result.status, data: result.data });
          continue;
        }
        if (result.status === 403) {
          // Withdrawn session: nothing will ever be accepted again.
          this.log.warn("outbox: session closed (403); keeping", this.items.length, "items");
          this.stopped = true;
          this.#notify();
          break;
        }
        this.failures += 1;
        this.#notify();
        const delay = Math.min(BACKOFF_CAP_MS, BACKOFF_FIRST_MS * 2 ** (this.failures - 1));
        this.retryTimer = setTimeout(() => {
          this.retryTimer = null;
          this.#pump();
        }, delay);
        break;
      }
    } finally {
      this.sending = false;
    }
    if (this.items.length === 0) {
      const waiters = this.drainWaiters.splice(0);
      for (const resolve of waiters) resolve();
    }
  }

  #drop(item) {
    const index = this.items.indexOf(item);
    if (index >= 0) this.items.splice(index, 1);
    this.#save();
    this.#notify();
  }

  #load() {
    try {
      const text = this.storage.getItem(this.storageKey);
      const items = text ? JSON.parse(text) : [];
      return Array.isArray(items) ? items : [];
    } catch (error) {
      this.log.warn("outbox: unreadable localStorage, starting empty", error);
      return [];
    }
  }

  #save() {
    try {
      this.storage.setItem(this.storageKey, JSON.stringify(this.items));
    } catch (error) {
      // Storage full or disabled: the in-memory queue still retries until acknowledged.
      this.log.warn("outbox: could not persist the queue", error);
    }
  }

  #notify() {
    const state = this.state();
    for (const listener of this.listeners) listener(state);
  }
}
