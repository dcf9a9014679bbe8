// The designer page: the config text with validation as one types (the loader's error beside the
// line it names), the maze editor kept in step with the text's layouts both ways, Save (PUT), the
// solve after a save (the solve-job API with its progress, else the sync preview.json), every
// maze x condition drawn with a trajectory that plays on request, and "preview as participant".
// Text is set with textContent only.
import { callApi, refusal } from "./api.js";
import { findLayouts, PALETTE } from "./layouts.js";
import { MazeEditor } from "./maze_editor.js";
import { drawCondition, showRobot, stateSuffixes } from "./preview_draw.js";

const VALIDATE_MS = 300; // debounce: one request per pause in typing
const REDRAW_MS = 120;
const PROGRESS_AFTER_MS = 400; // a solve quicker than this shows no bar
const POLL_MS = 500;
const STEP_MS = 180; // a played trajectory's pace

const root = document.getElementById("designer");
const slug = root.dataset.slug;
const csrf = root.dataset.csrf;
const editable = root.dataset.editable === "1";
const q = (role) => root.querySelector(`[data-role="${role}"]`);
const text = q("text");
const gutter = q("gutter");
const lane = q("lane");
const validation = q("validation");
const outcome = q("outcome");
const studyUrl = `/api/admin/studies/${encodeURIComponent(slug)}`;

// ---- the text: line numbers, the error beside its line -------------------------------------

let lineCount = 0;
let errorLine = null;

function lineHeight() {
  return parseFloat(getComputedStyle(text).lineHeight) || 18;
}

function drawGutter() {
  const n = text.value.split("\n").length;
  if (n !== lineCount) {
    lineCount = n;
    const frag = document.createDocumentFragment();
    for (let i = 1; i <= n; i++) {
      const d = document.createElement("div");
      d.className = "ln";
      d.dataset.line = String(i);
      d.textContent = String(i);
      frag.append(d);
    }
    gutter.replaceChildren(frag);
  }
  for (const old of gutter.querySelectorAll(".ln.err")) { old.classList.remove("err"); old.removeAttribute("data-testid"); }
  if (errorLine !== null) {
    const mark = gutter.querySelector(`.ln[data-line="${errorLine}"]`);
    if (mark) { mark.classList.add("err"); mark.dataset.testid = "error-marker"; mark.title = "the error is on this line"; }
  }
  syncScroll();
}

function syncScroll() {
  gutter.scrollTop = text.scrollTop;
  const note = lane.firstElementChild;
  if (note && errorLine !== null) {
    const top = parseFloat(getComputedStyle(text).paddingTop) + (errorLine - 1) * lineHeight() - text.scrollTop;
    note.style.top = `${top}px`;
    note.hidden = top < -lineHeight() || top > text.clientHeight;
  }
}

// err: {message, line} or null (valid). The message sits beside its line; one without a line is
// shown under the editor only.
function showError(err, prefix = "") {
  errorLine = err && Number.isInteger(err.line) ? err.line : null;
  lane.replaceChildren();
  if (err && errorLine !== null) {
    const note = document.createElement("div");
    note.className = "line-error";
    note.dataset.testid = "line-error";
    note.dataset.line = String(errorLine);
    note.textContent = `line ${errorLine}: ${err.message}`;
    lane.append(note);
  }
  validation.className = `validation ${err ? "error" : "ok"}`;
  validation.textContent = err ? `${prefix}${err.message}` : "Valid: the loader accepts this text.";
  if (err && errorLine !== null) {
    const go = document.createElement("button");
    go.type = "button";
    go.dataset.testid = "go-to-error";
    go.textContent = `Go to line ${errorLine}`;
    go.addEventListener("click", () => goToLine(errorLine));
    validation.append(" ", go);
  }
  validation.dataset.state = err ? "invalid" : "valid";
  drawGutter();
}

// The caret to the start of `line`, scrolled into the middle of the editor.
function goToLine(line) {
  const lines = text.value.split("\n");
  const at = lines.slice(0, line - 1).reduce((n, l) => n + l.length + 1, 0);
  text.focus();
  text.setSelectionRange(at, at);
  text.scrollTop = Math.max(0, (line - 1) * lineHeight() - text.clientHeight / 2);
  syncScroll();
}

let validateTimer = null;
let validateSeq = 0;
async function validate() {
  const seq = ++validateSeq;
  validation.dataset.state = "checking";
  const result = await callApi("/api/admin/studies/validate", { method: "POST", body: { config_toml: text.value }, csrf });
  if (seq !== validateSeq) return; // a later keystroke's answer is the one that counts
  if (!result.ok) { showError({ message: refusal(result), line: null }, "Not checked: "); return; }
  showError(result.data.ok ? null : result.data.errors[0]);
}

// ---- the mazes: text -> grid, painting -> text --------------------------------------------

const choice = q("maze-choice");
const palette = q("palette");
let layouts = [];
let tool = "#";
const editor = new MazeEditor(q("maze-grid"), { editable, tool: () => tool, onPaint: rewriteRows });

function buildPalette(kind) {
  if (!palette || palette.dataset.kind === kind) return;
  palette.dataset.kind = kind;
  palette.querySelectorAll("label").forEach((l) => l.remove());
  for (const [ch, name] of PALETTE[kind] || PALETTE.maze) {
    const label = document.createElement("label");
    const input = document.createElement("input");
    Object.assign(input, { type: "radio", name: "tool", value: ch, checked: ch === tool });
    input.dataset.testid = `tool-${name}`;
    input.addEventListener("change", () => { tool = ch; });
    const swatch = document.createElement("span");
    swatch.className = `swatch-${name}`;
    swatch.textContent = ch;
    label.append(input, swatch, ` ${name}`);
    palette.append(label);
  }
  if (!(PALETTE[kind] || []).some(([ch]) => ch === tool)) { tool = "#"; palette.querySelector("input").checked = true; }
}

function redrawMazes() {
  layouts = findLayouts(text.value);
  const names = layouts.map((l) => l.name);
  const chosen = choice.value;
  if ([...choice.options].map((o) => o.value).join("\n") !== names.join("\n")) {
    choice.replaceChildren(...names.map((n) => Object.assign(document.createElement("option"), { value: n, textContent: n })));
    if (names.includes(chosen)) choice.value = chosen;
  }
  const layout = layouts.find((l) => l.name === choice.value);
  q("maze-note").textContent = layout ? "" : "No maze layout in the text.";
  if (!layout) { q("maze-grid").replaceChildren(); return; }
  buildPalette(layout.kind);
  const same = editor.layout && editor.layout.name === layout.name && editor.layout.rows.join("\n") === layout.rows.join("\n");
  if (!same) editor.show(layout);
}

// A painted stroke: the changed rows written back into their lines of the text.
function rewriteRows(painted, changed) {
  const current = findLayouts(text.value).find((l) => l.name === painted.name);
  if (!current) return;
  const lines = text.value.split("\n");
  for (const i of changed) {
    if (i >= current.lines.length) continue;
    lines[current.lines[i]] = painted.rows[i] + current.tails[i];
  }
  const { scrollTop, selectionStart, selectionEnd } = text;
  text.value = lines.join("\n");
  text.setSelectionRange(selectionStart, selectionEnd);
  text.scrollTop = scrollTop;
  editor.redrawRows(changed);
  textChanged();
}

choice.addEventListener("change", redrawMazes);

// ---- typing ------------------------------------------------------------------------------------

let redrawTimer = null;
function textChanged() {
  drawGutter();
  validation.dataset.state = "pending"; // until the validator answers for this text
  clearTimeout(validateTimer);
  validateTimer = setTimeout(validate, VALIDATE_MS);
  clearTimeout(redrawTimer);
  redrawTimer = setTimeout(redrawMazes, REDRAW_MS);
  if (editable) outcome.textContent = "";
}
text.addEventListener("input", textChanged);
text.addEventListener("scroll", syncScroll);

// ---- save and solve ----------------------------------------------------------------------------

const progress = q("progress");
const solveText = q("solve-text");
const previews = q("previews");
let solveGen = 0;
let savedText = text.value; // the stored draft's text, as far as this page knows
let solved = null; // the preview on screen

async function save(button) {
  button.disabled = true;
  try {
    const body = { config_toml: text.value };
    const result = await callApi(studyUrl, { method: "PUT", body, csrf });
    if (result.ok) {
      savedText = body.config_toml;
      outcome.className = "ok";
      outcome.textContent = `Saved: version ${result.data.version}.`;
      root.ownerDocument.querySelector("[data-testid=version]").textContent = String(result.data.version);
      showError(null);
      solve();
      return;
    }
    outcome.className = "error";
    outcome.textContent = `Not saved (the stored draft is unchanged): ${refusal(result)}`;
    if (result.status === 422) {
      // The refusal's line: the validator names it for the same loader error.
      const check = await callApi("/api/admin/studies/validate", { method: "POST", body, csrf });
      const err = check.ok && !check.data.ok ? check.data.errors[0] : { message: refusal(result), line: null };
      showError(err);
    }
  } finally {
    button.disabled = false;
  }
}

function setProgress(fraction, label) {
  progress.value = fraction;
  solveText.textContent = label;
}

async function solve() {
  const gen = ++solveGen;
  const slow = setTimeout(() => { if (gen === solveGen) progress.hidden = false; }, PROGRESS_AFTER_MS);
  root.dataset.solving = "1";
  previews.classList.add("stale");
  setProgress(0, "Solving…");
  try {
    const data = await solveData(gen);
    if (gen !== solveGen || data === null) return;
    solved = data;
    drawPreviews(data);
    setProgress(1, "");
  } finally {
    if (gen === solveGen) {
      clearTimeout(slow);
      progress.hidden = true;
      previews.classList.remove("stale");
      delete root.dataset.solving;
      root.dataset.solved = String(gen);
    }
  }
}

// The preview body: from a solve job (its progress shown) when the server has the job API, else
// from the sync route. null when superseded or failed (the failure shown).
async function solveData(gen) {
  const started = await callApi(`${studyUrl}/solve`, { method: "POST", csrf });
  if (started.status === 404 || started.status === 405) {
    const sync = await callApi(`${studyUrl}/preview.json`);
    if (!sync.ok) { setProgress(0, `Could not solve: ${refusal(sync)}`); return null; }
    return sync.data;
  }
  if (!started.ok) { setProgress(0, `Could not solve: ${refusal(started)}`); return null; }
  const job = started.data.job;
  for (;;) {
    if (gen !== solveGen) return null;
    const state = await callApi(`/api/admin/jobs/${encodeURIComponent(job)}`);
    if (!state.ok) { setProgress(0, `Could not follow the solve: ${refusal(state)}`); return null; }
    const s = state.data;
    if (s.status === "done") {
      const result = await callApi(s.result || `/api/admin/jobs/${encodeURIComponent(job)}/result.json`);
      if (!result.ok) { setProgress(0, `Could not read the solve: ${refusal(result)}`); return null; }
      return result.data;
    }
    if (s.status === "failed") { setProgress(0, `The solve failed: ${s.error || s.message || "no reason given"}`); return null; }
    setProgress(Number(s.progress) || 0, `Solving… ${Math.round((Number(s.progress) || 0) * 100)} %${s.message ? ` (${s.message})` : ""}`);
    await new Promise((resolve) => setTimeout(resolve, POLL_MS));
  }
}

// A grid whose states are more than a cell: the arrows of one state at a time (tank, heading).
const stateChoice = q("state-choice");
stateChoice.addEventListener("change", () => { if (solved) drawPreviews(solved); });

function chooseStates(data) {
  const first = Object.values(data.mazes || {}).map((m) => Object.values(m.conditions)[0]).find(Boolean);
  const suffixes = first ? stateSuffixes(first) : [];
  const label = stateChoice.closest("label");
  label.hidden = suffixes.length === 0;
  const values = [...stateChoice.options].map((o) => o.value);
  if (values.join() !== suffixes.join()) {
    stateChoice.replaceChildren(...suffixes.map((v) => Object.assign(document.createElement("option"), { value: v, textContent: v })));
  }
  return suffixes.length ? stateChoice.value : null;
}

function drawPreviews(data) {
  stopPlaying();
  const state = chooseStates(data);
  const sections = Object.entries(data.mazes || {}).map(([maze, m]) => {
    const section = document.createElement("section");
    section.className = "maze-preview";
    section.dataset.maze = maze;
    const h = document.createElement("h3");
    h.textContent = maze;
    const row = document.createElement("div");
    row.className = "conditions";
    for (const [key, condition] of Object.entries(m.conditions)) {
      const figure = drawCondition(maze, key, m.layout, condition, state);
      const play = document.createElement("button");
      play.type = "button";
      play.className = "play";
      play.textContent = "Play a trajectory";
      play.dataset.testid = "play";
      play.addEventListener("click", () => playTrajectory(figure, play));
      figure.querySelector("figcaption").append(" ", play);
      row.append(figure);
    }
    section.append(h, row);
    return section;
  });
  previews.replaceChildren(...sections);
}

// ---- a sampled trajectory, played ---------------------------------------------------------------

let playing = null; // {timer, figure, button}

function stopPlaying() {
  if (!playing) return;
  clearInterval(playing.timer);
  playing.button.textContent = "Play a trajectory";
  delete playing.figure.dataset.playing;
  playing = null;
}

async function playTrajectory(figure, button) {
  if (playing && playing.figure === figure) { stopPlaying(); return; }
  stopPlaying();
  const seed = crypto.getRandomValues(new Uint32Array(1))[0];
  const params = new URLSearchParams({ maze: figure.dataset.maze, condition: figure.dataset.condition, seed: String(seed) });
  button.disabled = true;
  const result = await callApi(`${studyUrl}/sample.json?${params}`);
  button.disabled = false;
  if (!result.ok) { button.textContent = `Could not sample: ${refusal(result)}`; return; }
  const { cells } = result.data;
  figure.dataset.trajectory = cells.join(" ");
  let k = 0;
  showRobot(figure, cells, 0);
  button.textContent = "Stop";
  figure.dataset.playing = "1";
  playing = {
    figure, button,
    timer: setInterval(() => {
      k += 1;
      if (k >= cells.length) { stopPlaying(); figure.dataset.played = "1"; return; }
      showRobot(figure, cells, k);
    }, STEP_MS),
  };
}

// ---- preview as participant ---------------------------------------------------------------------

q("pilot").addEventListener("click", async (event) => {
  const button = event.currentTarget;
  // The tab opens within the click (a popup blocker allows that), then goes to the pilot link.
  const tab = window.open("", "_blank");
  if (tab) tab.opener = null;
  button.disabled = true;
  const result = await callApi(`${studyUrl}/pilot-links`, { method: "POST", csrf });
  button.disabled = false;
  if (!result.ok) {
    if (tab) tab.close();
    outcome.className = "error";
    outcome.textContent = `No pilot link: ${refusal(result)}`;
    return;
  }
  const url = new URL(result.data.url, window.location.origin).href;
  if (tab) tab.location.href = url;
  else window.location.assign(url);
  outcome.className = "ok";
  outcome.textContent = "A pilot session opened in a new tab.";
});

if (editable) {
  const saveButton = q("save");
  saveButton.addEventListener("click", () => save(saveButton));
  text.addEventListener("keydown", (event) => {
    if ((event.ctrlKey || event.metaKey) && event.key === "s") { event.preventDefault(); save(saveButton); }
  });
  // Text typed or painted but not saved is not lost to a stray click on a link.
  window.addEventListener("beforeunload", (event) => {
    if (text.value !== savedText) event.preventDefault();
  });
}

drawGutter();
redrawMazes();
if (editable) validate();
solve();
