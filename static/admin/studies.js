// The studies page: every study from GET /api/admin/studies as a table, with its allowed status
// changes, duplicate as draft, its TOML, the participant link (copy button) and a pilot link; a new
// draft from pasted text or from a copy. Every outcome is shown beside its control; text is set
// with textContent only (slugs and messages are data, never markup).
import { callApi, refusal } from "./api.js";
import { formatTimes } from "./common.js";

const root = document.getElementById("studies");
const csrf = root.dataset.csrf;
const rowsEl = root.querySelector("[data-role=rows]");
const loadError = root.querySelector("[data-role=load-error]");
// draft -> open <-> paused -> closed (docs/studies.md); closing is final, so it asks twice.
const TRANSITIONS = {
  draft: [["open", "Open"]],
  open: [["pause", "Pause"], ["close", "Close"]],
  paused: [["open", "Open again"], ["close", "Close"]],
  closed: [],
};
const outcomes = new Map(); // slug -> {text, error, link}: kept across a re-render of the rows
let studies = [];
const createOutput = document.querySelector("[data-role=create-outcome]");
const deletedNote = root.querySelector("[data-role=deleted]");

function el(tag, attrs = {}, text = null) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (text !== null) node.textContent = text;
  return node;
}

function participantLink(slug) {
  return `${window.location.origin}/s/${encodeURIComponent(slug)}/?participant=`;
}

function copyButton(text, label) {
  const b = el("button", { type: "button", class: "copy", "aria-label": label, title: label }, "copy");
  b.dataset.copy = text;
  return b;
}

function showOutcome(slug, outcome) {
  outcomes.set(slug, outcome);
  const out = rowsEl.querySelector(`output[data-slug="${CSS.escape(slug)}"]`);
  if (out) fillOutcome(out, outcome);
}

function fillOutcome(out, { text, error = false, link = null }) {
  out.className = error ? "error" : "ok";
  out.replaceChildren(document.createTextNode(text));
  if (link) {
    const a = el("a", { href: link.href, target: "_blank", rel: "noopener", "data-testid": link.testid }, link.label);
    out.append(" ", a);
    if (link.copy) out.append(" ", copyButton(link.copy, "copy the link"));
  }
}

function actionButton(study, action, label) {
  const b = el("button", { type: "button", "data-action": action, "data-testid": `${action}-${study.slug}` }, label);
  b.addEventListener("click", () => statusChange(study.slug, action, b));
  return b;
}

function row(study) {
  const tr = el("tr", { "data-slug": study.slug, "data-status": study.status });
  const name = el("td");
  name.append(el("a", { href: `/admin/studies/${encodeURIComponent(study.slug)}`, "data-testid": "study-link" }, study.slug));
  name.append(" ", el("a", { href: `/admin/studies/${encodeURIComponent(study.slug)}/dashboard`, class: "small", "data-testid": "dashboard-link" }, "dashboard"));
  name.append(el("br"), el("small", {}, `${study.source} · ${study.created_by}`));
  const status = el("td", { "data-testid": "study-status" });
  status.append(el("span", { class: `status status-${study.status}` }, study.status));
  const p = study.participants || {};
  const counts = el("td", { class: "counts" },
    `${p.in_progress ?? 0} in progress${p.abandoned ? ` (${p.abandoned} abandoned)` : ""} · ${p.completed ?? 0} completed · ${p.withdrawn ?? 0} withdrawn · ${p.pilot ?? 0} pilot`);
  const version = el("td", { class: "num" }, String(study.version));
  const created = el("td");
  const time = el("time", { datetime: study.created_at, title: `${study.created_at.slice(0, 10)} ${study.created_at.slice(11, 19)} UTC` },
    study.created_at);
  created.append(time);

  const actions = el("td", { class: "actions" });
  for (const [action, label] of TRANSITIONS[study.status] || []) actions.append(actionButton(study, action, label));
  if (study.status === "draft") {
    const del = el("button", { type: "button", class: "danger", "data-testid": `delete-${study.slug}` }, "Delete");
    del.addEventListener("click", () => deleteDraft(study.slug, del));
    actions.append(del);
  }
  const dup = el("button", { type: "button", "data-testid": `duplicate-${study.slug}` }, "Duplicate as draft");
  dup.addEventListener("click", () => duplicate(study.slug, dup));
  actions.append(dup);
  actions.append(el("a", { href: `/api/admin/studies/${encodeURIComponent(study.slug)}/config.toml`, download: `${study.slug}.toml`, "data-testid": `toml-${study.slug}` }, "TOML"));
  const out = el("output", { "data-slug": study.slug, "data-testid": `outcome-${study.slug}`, "aria-live": "polite" });
  if (outcomes.has(study.slug)) fillOutcome(out, outcomes.get(study.slug));
  actions.append(out);

  const links = el("td", { class: "links" });
  const link = participantLink(study.slug);
  links.append(el("code", { title: "the participant link: append the participant's id" }, `/s/${study.slug}/?participant=`));
  links.append(" ", copyButton(link, `copy the participant link of ${study.slug}`));
  const pilot = el("button", { type: "button", "data-testid": `pilot-${study.slug}` }, "Create pilot link");
  pilot.addEventListener("click", () => pilotLink(study.slug, pilot));
  links.append(el("br"), pilot);
  tr.append(name, status, counts, version, created, actions, links);
  return tr;
}

function render() {
  rowsEl.replaceChildren(...(studies.length ? studies.map(row) : [el("tr", {}, "No study yet.")]));
  formatTimes(rowsEl);
  const select = document.querySelector("[data-role=copy-of]");
  const chosen = select.value;
  select.replaceChildren(...studies.map((s) => el("option", { value: s.slug }, s.slug)));
  if (studies.some((s) => s.slug === chosen)) select.value = chosen;
  root.dataset.ready = "1";
}

async function load() {
  const result = await callApi("/api/admin/studies");
  if (!result.ok) {
    loadError.hidden = false;
    loadError.textContent = `Could not load the studies: ${refusal(result)}`;
    return;
  }
  loadError.hidden = true;
  studies = result.data.studies;
  render();
}

async function busy(button, work) {
  button.disabled = true;
  try { await work(); } finally { button.disabled = false; }
}

// A final action asks twice: the first click turns the button into "<label> for good?" for 5 s.
function confirmedTwice(slug, button, label, warning) {
  if (button.dataset.confirm === "1") return true;
  button.dataset.confirm = "1";
  button.textContent = `${label} for good?`;
  showOutcome(slug, { text: warning });
  setTimeout(() => { button.dataset.confirm = ""; button.textContent = label; }, 5000);
  return false;
}

async function statusChange(slug, action, button) {
  if (action === "close" && !confirmedTwice(slug, button, "Close",
    "Closing is final (its data stays): click again to close.")) return;
  await busy(button, async () => {
    const result = await callApi(`/api/admin/studies/${encodeURIComponent(slug)}/${action}`, { method: "POST", csrf });
    if (result.ok) outcomes.set(slug, { text: `Now ${result.data.status}.` });
    else outcomes.set(slug, { text: refusal(result), error: true });
    await load();
  });
}

// A draft without participants may go (audited); it asks twice, as closing does.
async function deleteDraft(slug, button) {
  if (!confirmedTwice(slug, button, "Delete",
    "Deleting removes the draft and its text: click again to delete.")) return;
  await busy(button, async () => {
    const result = await callApi(`/api/admin/studies/${encodeURIComponent(slug)}`, { method: "DELETE", csrf });
    if (!result.ok) { showOutcome(slug, { text: `Not deleted: ${refusal(result)}`, error: true }); return; }
    outcomes.delete(slug);
    await load();
    deletedNote.textContent = `Draft ${slug} deleted.`;
  });
}

// formOutput: the <output> of the form below the table, else the outcome goes beside the row.
async function duplicate(slug, button, formOutput = null) {
  const report = (outcome) => (formOutput ? fillOutcome(formOutput, outcome) : showOutcome(slug, outcome));
  await busy(button, async () => {
    const result = await callApi(`/api/admin/studies/${encodeURIComponent(slug)}/duplicate`, { method: "POST", csrf });
    if (!result.ok) {
      report({ text: `Not duplicated: ${refusal(result)}`, error: true });
      return;
    }
    const made = result.data.slug;
    report({ text: `Draft ${made} made.`, link: { href: `/admin/studies/${encodeURIComponent(made)}`, label: "Open its designer", testid: "new-draft-link" } });
    await load();
  });
}

async function pilotLink(slug, button) {
  await busy(button, async () => {
    const result = await callApi(`/api/admin/studies/${encodeURIComponent(slug)}/pilot-links`, { method: "POST", csrf });
    if (!result.ok) {
      showOutcome(slug, { text: `No pilot link: ${refusal(result)}`, error: true });
      return;
    }
    const href = new URL(result.data.url, window.location.origin).href;
    showOutcome(slug, { text: "Pilot link:", link: { href, label: "open", copy: href, testid: "pilot-link" } });
  });
}

document.querySelector("[data-testid=new-from-text]").addEventListener("submit", async (event) => {
  event.preventDefault();
  const form = event.currentTarget;
  const button = form.querySelector("button[type=submit]");
  await busy(button, async () => {
    const text = form.elements.config_toml.value;
    const result = await callApi("/api/admin/studies", { method: "POST", body: { config_toml: text }, csrf });
    if (!result.ok) {
      fillOutcome(createOutput, { text: `Not created: ${refusal(result)}`, error: true });
      return;
    }
    const made = result.data.slug;
    form.reset();
    fillOutcome(createOutput, { text: `Draft ${made} made.`, link: { href: `/admin/studies/${encodeURIComponent(made)}`, label: "Open its designer", testid: "new-draft-link" } });
    await load();
  });
});

document.querySelector("[data-testid=new-from-copy]").addEventListener("submit", async (event) => {
  event.preventDefault();
  const form = event.currentTarget;
  const slug = form.elements.slug.value;
  if (!slug) return;
  await duplicate(slug, form.querySelector("button[type=submit]"), form.querySelector("[data-role=copy-outcome]"));
});

load();
