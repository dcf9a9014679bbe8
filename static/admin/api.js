// The admin pages' JSON calls: same-origin cookie, the page's CSRF token on every change, and one
// answer shape {ok, status, data} whatever the server said (a network failure is status 0), so a
// page shows the outcome beside its control instead of throwing. Touches no DOM.

export async function callApi(url, { method = "GET", body = undefined, csrf = "" } = {}) {
  const headers = { Accept: "application/json" };
  if (method !== "GET") headers["X-CSRF-Token"] = csrf;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let resp;
  try {
    resp = await fetch(url, {
      method, credentials: "same-origin", headers,
      body: body === undefined ? undefined : JSON.stringify(body),
    });
  } catch (err) {
    return { ok: false, status: 0, data: { detail: `the server could not be reached (${err.message})` } };
  }
  if (resp.redirected && new URL(resp.url).pathname === "/admin/login") {
    window.location.assign("/admin/login");
    return { ok: false, status: 401, data: { detail: "logged out" } };
  }
  let data = null;
  try { data = await resp.json(); } catch (_err) { data = null; }
  return { ok: resp.ok, status: resp.status, data };
}

// The text of a refusal: {"detail": "..."} (a string, or FastAPI's list), {"message"}, else the status.
export function refusal(result) {
  const d = result.data || {};
  if (typeof d.message === "string") return d.message;
  if (typeof d.detail === "string") return d.detail;
  if (Array.isArray(d.detail) && d.detail.length) return d.detail.map((e) => e.msg || String(e)).join("; ");
  return result.status ? `the server answered ${result.status}` : "no answer from the server";
}
