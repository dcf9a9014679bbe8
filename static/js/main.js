// Boot: read the server's state; before consent, the device check and the consent page (no
// session exists until the participant agrees); then rebuild the flow, resume at the exact step,
// wire the outbox to the "saving…" mark and the page events (blur/focus, visibility, fullscreen,
// reload) to the outbox. Every text shown comes from the study config (protocol).

import { Outbox, getJson, newClientId, postJson, setApiBase } from "./net.js";
import { passDeviceCheck } from "./device.js";
import { setProgress, setProgressText, setSaving } from "./render.js";
import { mazeTrial } from "./task.js";
import {
  blockIntroScreen,
  completionScreen,
  consentScreen,
  declinedScreen,
  deviceScreen,
  errorScreen,
  finalScreen,
  infoScreen,
  questionnaireScreen,
  waitingScreen,
} from "./screens.js";

const REDIRECT_AFTER_MS = 5000;
const LATE_AFTER_MS = 1000;

const app = document.getElementById("app");
const progressBar = document.querySelector("[data-testid=progress]");
const progressLabel = document.querySelector("[data-testid=progress-label]");
const savingMark = document.querySelector("[data-testid=saving]");
const fullscreenButton = document.querySelector("[data-testid=fullscreen]");
const pilotBar = document.querySelector("[data-testid=pilot-bar]");

setApiBase(document.documentElement.dataset.base);

let outbox = null;
let where = { block: null, maze_position: null, step: null }; // for page events

function sleep(ms) {
  return new Promise((resolve) => setTimeout(resolve, ms));
}

// Calls without a client_id (consent, complete) are idempotent on the server; retried until answered.
async function postWithRetry(url, body, acceptStatuses = []) {
  for (let attempt = 0; ; attempt += 1) {
    try {
      const result = await postJson(url, body);
      if (result.ok || acceptStatuses.includes(result.status)) return result;
      if (result.status >= 400 && result.status < 500 && ![401, 408, 429].includes(result.status)) return result;
    } catch {
      // network error: retry
    }
    await sleep(Math.min(8000, 500 * 2 ** attempt));
  }
}

function logEvent(kind, detail, extra = {}) {
  if (!outbox) return;
  const body = { client_id: newClientId(), kind, client_ts: performance.now() };
  const context = { ...where, ...extra };
  for (const field of ["block", "maze_position", "step"]) {
    if (context[field] !== null && context[field] !== undefined) body[field] = context[field];
  }
  if (detail) body.detail = String(detail).slice(0, 500);
  outbox.enqueue("/api/events", body);
}

function watchPage(protocol) {
  window.addEventListener("blur", () => logEvent("blur"));
  window.addEventListener("focus", () => logEvent("focus"));
  document.addEventListener("visibilitychange", () => {
    logEvent(document.visibilityState === "hidden" ? "visibility_hidden" : "visibility_visible");
  });
  window.addEventListener("offline", () => logEvent("offline"));
  window.addEventListener("online", () => {
    logEvent("online");
    outbox.kick();
  });
  // Each fullscreenchange is one change, but it can be handled after the next change has
  // happened (entered and left within a frame), when document.fullscreenElement already says
  // "out": the direction comes from counting the changes, not from the state at handling time.
  let inFullscreen = document.fullscreenElement !== null;
  document.addEventListener("fullscreenchange", () => {
    inFullscreen = !inFullscreen;
    logEvent(inFullscreen ? "fullscreen_enter" : "fullscreen_exit");
    fullscreenButton.hidden = document.fullscreenElement !== null || !protocol.fullscreen;
  });
  if (protocol.fullscreen && document.fullscreenEnabled) {
    fullscreenButton.hidden = false;
    fullscreenButton.addEventListener("click", () => {
      document.documentElement.requestFullscreen().catch((error) => logEvent("fullscreen_exit", `refused: ${error}`));
    });
  }
}

function navigationType() {
  const navigation = performance.getEntriesByType("navigation")[0];
  return navigation ? navigation.type : "navigate";
}

function colorCss(protocol, name) {
  return (protocol.colors && protocol.colors[name]) || name;
}

function markerOf(protocol, name) {
  return (protocol.markers && protocol.markers[name]) || "";
}

// The pilot bar (pilot sessions only): skip the rest of this maze, or of this block.
let skip = null; // {what: "maze" | "block", block}
let currentRun = null;
let currentBlock = null;

function setUpPilotBar(state) {
  if (!state.pilot || !pilotBar) return;
  pilotBar.hidden = false;
  pilotBar.querySelector("[data-testid=pilot-skip-maze]").addEventListener("click", () => {
    if (!currentRun) return;
    skip = { what: "maze", block: currentBlock };
    currentRun.abort();
  });
  pilotBar.querySelector("[data-testid=pilot-skip-block]").addEventListener("click", () => {
    if (currentBlock === null) return;
    skip = { what: "block", block: currentBlock };
    if (currentRun) currentRun.abort();
  });
}

// The study as a list of steps, each knowing whether the server (or the local outbox) has it.
function buildFlow(state) {
  const { protocol, trials } = state;
  const queued = (url) => outbox.pendingBodies(url);
  const queuedPredictions = queued("/api/predictions");
  const doneSteps = (trial) => {
    const steps = new Set(trial.answered);
    for (const body of queuedPredictions) {
      if (body.block === trial.block && body.maze_position === trial.maze_position) steps.add(body.step);
    }
    return steps;
  };
  const questionnaireDone = new Set(state.questionnaires_done);
  for (const body of queued("/api/questionnaire")) questionnaireDone.add(body.block);
  const finalDone = state.final_done || queued("/api/final").length > 0;

  const steps = [];
  steps.push({ kind: "consent", done: state.consented });
  steps.push({ kind: "info", name: "instructions", html: protocol.instructions_html });
  const practice = trials.filter((t) => t.phase === "practice");
  const test = trials.filter((t) => t.phase !== "practice");
  if (practice.length) steps.push({ kind: "info", name: "practice-intro", html: protocol.practice_intro_html });
  for (const trial of practice) steps.push({ kind: "trial", trial, answered: doneSteps(trial) });
  if (test.length) steps.push({ kind: "info", name: "test-intro", html: protocol.test_intro_html });
  const blocks = [...new Set(test.map((t) => t.block))].sort((a, b) => a - b);
  for (const block of blocks) {
    const blockTrials = test.filter((t) => t.block === block).sort((a, b) => a.maze_position - b.maze_position);
    const color = blockTrials[0].robot_color;
    steps.push({ kind: "block-intro", block, blocks: blocks.length, color });
    for (const trial of blockTrials) steps.push({ kind: "trial", trial, answered: doneSteps(trial) });
    steps.push({ kind: "questionnaire", block, color, done: questionnaireDone.has(block) });
  }
  steps.push({ kind: "final", done: finalDone });

  for (const step of steps) {
    if (step.kind === "trial") {
      step.done = step.answered.size >= step.trial.steps;
      step.started = step.answered.size > 0;
    } else if (step.kind !== "info" && step.kind !== "block-intro") {
      step.started = step.done;
    }
  }
  // An information screen is behind the participant once anything after it has been answered.
  let laterStarted = false;
  for (let i = steps.length - 1; i >= 0; i -= 1) {
    const step = steps[i];
    if (step.kind === "info" || step.kind === "block-intro") step.done = laterStarted;
    else if (step.kind !== "consent") laterStarted = laterStarted || step.started;
  }
  const colors = blocks.map((b) => test.find((t) => t.block === b).robot_color);
  // Progress counts mazes, questionnaires and the final questionnaire as units (a maze by its
  // share of answered steps), so a questionnaire moves the bar too.
  const units = steps.filter((s) => ["trial", "questionnaire", "final"].includes(s.kind));
  const mazesPerBlock = blocks.length ? test.filter((t) => t.block === blocks[0]).length : 0;
  return { steps, colors, units, blocks: blocks.length, mazesPerBlock };
}

function firstUnanswered(trial, answered) {
  for (let step = 0; step < trial.steps; step += 1) if (!answered.has(step)) return step;
  return trial.steps;
}

function progressFraction(flow) {
  let done = 0;
  for (const unit of flow.units) {
    if (unit.kind === "trial") done += Math.min(unit.answered.size, unit.trial.steps) / Math.max(1, unit.trial.steps);
    else if (unit.done) done += 1;
  }
  return flow.units.length ? done / flow.units.length : 0;
}

// "Robot 2 of 3 · maze 4 of 7", "Robot 2 of 3 · questions", "Practice", "About you".
function whereText(flow, step) {
  if (!step) return "";
  if (step.kind === "trial" && step.trial.phase === "practice") return "Practice";
  if (step.kind === "trial") return `Robot ${step.trial.block} of ${flow.blocks} · maze ${step.trial.maze_position + 1} of ${flow.mazesPerBlock}`;
  if (step.kind === "block-intro") return `Robot ${step.block} of ${flow.blocks}`;
  if (step.kind === "questionnaire") return `Robot ${step.block} of ${flow.blocks} · questions`;
  if (step.kind === "final") return "Last questions";
  return "";
}

// The robot's move at `step` of `trial`: in the state (upfront, or already answered), else from
// the acknowledgement of the prediction (this page's, or one still queued from before a reload).
// A trial with states (firefighter, oriented) also gets the state key after the move.
function revealer(protocol, trial) {
  return (step, clientId) => {
    if (protocol.reveal === "upfront" || step < trial.actions.length) {
      const move = { robot_action: trial.actions[step], next_cell: trial.cells[step + 1] };
      if (trial.states) move.next_state = trial.states[step + 1];
      return Promise.resolve(move);
    }
    let id = clientId;
    if (!id) {
      const queued = outbox.pendingBodies("/api/predictions").find(
        (b) => b.block === trial.block && b.maze_position === trial.maze_position && b.step === step,
      );
      if (!queued) return Promise.reject(new Error(`no move known for step ${step}`));
      id = queued.client_id;
    }
    return outbox.acked(id);
  };
}

async function runFlow(state) {
  const { protocol } = state;
  const flow = buildFlow(state);
  const updateProgress = (step) => {
    setProgress(progressBar, progressFraction(flow));
    if (step !== undefined) setProgressText(progressLabel, whereText(flow, step));
  };
  updateProgress();
  const startIndex = flow.steps.findIndex((s) => !s.done);
  // One "reload" event per page load that comes back into a study already under way (a reload,
  // or the same participant in another tab/browser), saying where it resumed.
  const resumeStep = flow.steps[startIndex];
  if (navigationType() === "reload" || (startIndex > 1 && resumeStep)) {
    let at = resumeStep ? resumeStep.kind : "end";
    const extra = {};
    if (resumeStep && resumeStep.kind === "trial") {
      const t = resumeStep.trial;
      extra.block = t.block;
      extra.maze_position = t.maze_position;
      extra.step = firstUnanswered(t, resumeStep.answered);
      at = `block ${t.block} maze ${t.maze_position} step ${extra.step}`;
    }
    logEvent("reload", `navigation ${navigationType()}; resumed at ${at}`, extra);
  }

  for (let i = Math.max(0, startIndex); i < flow.steps.length; i += 1) {
    const step = flow.steps[i];
    if (step.done) continue;
    if (skip && skip.what === "block" && step.kind === "trial" && step.trial.block === skip.block) continue;
    if (skip && step.kind !== "trial") skip = null;
    where = { block: null, maze_position: null, step: null };
    currentBlock = step.block ?? (step.kind === "trial" ? step.trial.block : null);
    updateProgress(step);
    if (step.kind === "consent") {
      // Consent was given on this page before the session existed (boot); nothing to ask.
    } else if (step.kind === "info") {
      await infoScreen(app, { name: step.name, html: step.html });
    } else if (step.kind === "block-intro") {
      await blockIntroScreen(app, {
        html: step.block === 1 ? protocol.first_block_intro_html : protocol.block_intro_html,
        colorName: step.color,
        colorCss: colorCss(protocol, step.color),
        marker: markerOf(protocol, step.color),
        block: step.block,
        blocks: step.blocks,
      });
    } else if (step.kind === "trial") {
      const { trial } = step;
      where = { block: trial.block, maze_position: trial.maze_position, step: null };
      const run = mazeTrial.run(app, {
        trial,
        start_step: firstUnanswered(trial, step.answered),
        robot_color: colorCss(protocol, trial.robot_color),
        robot_marker: markerOf(protocol, trial.robot_color),
        floor_color: protocol.floor_color,
        goal_color: protocol.goal_color,
        move_delay_ms: protocol.move_delay_ms,
        end_delay_ms: protocol.move_delay_ms,
        late_after_ms: LATE_AFTER_MS,
        key_feedback: Boolean(protocol.key_feedback),
        key_feedback_ms: protocol.key_feedback_ms,
        feedback: Boolean(protocol.feedback),
        reveal: revealer(protocol, trial),
        on_response(record) {
          const clientId = newClientId();
          outbox.enqueue("/api/predictions", { client_id: clientId, ...record });
          step.answered.add(record.step);
          updateProgress();
          return clientId;
        },
        on_early_press(press) {
          logEvent("early_press", `key ${press.key} at ${press.key_ts.toFixed(3)} ms`, {
            block: press.block,
            maze_position: press.maze_position,
            step: press.step,
          });
        },
      });
      currentRun = run;
      const result = await run.finished;
      currentRun = null;
      if (result.refused) {
        // The server refused a prediction for good (e.g. another tab answered this step): its
        // state is the truth; rebuild from it.
        await outbox.drained();
        return runFlow(await getJson("/api/session"));
      }
    } else if (step.kind === "questionnaire") {
      where = { block: step.block, maze_position: null, step: null };
      const answers = await questionnaireScreen(app, {
        items: protocol.items,
        labels: protocol.likert_labels,
        introHtml: protocol.questionnaire_intro_html,
        colorName: step.color,
        colorCss: colorCss(protocol, step.color),
        marker: markerOf(protocol, step.color),
      });
      outbox.enqueue("/api/questionnaire", { client_id: newClientId(), block: step.block, ...answers });
      step.done = true;
    } else if (step.kind === "final") {
      // Each robot once: a between-subject session shows the same robot in every block.
      const robots = [...new Set(flow.colors)];
      const answers = await finalScreen(app, {
        genders: protocol.genders,
        colors: robots,
        markers: protocol.markers ?? {},
        introHtml: protocol.final_intro_html,
        ageMin: protocol.age_min,
        ageMax: protocol.age_max,
        selfDescribeValue: protocol.self_describe_value,
        rankAnticipationPrompt: protocol.rank_anticipation_prompt,
        rankLogicPrompt: protocol.rank_logic_prompt,
      });
      outbox.enqueue("/api/final", { client_id: newClientId(), ...answers });
      step.done = true;
    }
    updateProgress();
  }
  currentBlock = null;
  return finish(protocol);
}

let completionAttempts = 0;
const MAX_COMPLETION_ATTEMPTS = 3;

async function finish(protocol) {
  where = { block: null, maze_position: null, step: null };
  completionAttempts += 1;
  if (outbox.pending > 0) waitingScreen(app, { text: "Saving your answers… please keep this page open." });
  await outbox.drained();
  waitingScreen(app, { text: "Finishing…" });
  const result = await postWithRetry("/api/complete", {}, [409]);
  if (result.status === 409) {
    // Something is missing on the server (e.g. a refused answer): rebuild from its state.
    const state = await getJson("/api/session");
    if (state.status === "completed") return showCompletion(protocol, state.completion_code, state.redirect_url);
    if (completionAttempts >= MAX_COMPLETION_ATTEMPTS) {
      // The server keeps refusing although nothing is left to ask: do not loop, say so.
      console.error("completion refused", result.data);
      errorScreen(app, { text: "Your answers are saved, but the study could not be closed. Please contact the researcher." });
      return undefined;
    }
    return runFlow(state);
  }
  if (!result.ok) throw new Error(`completion refused (${result.status})`);
  return showCompletion(protocol, result.data.completion_code, result.data.redirect_url);
}

function showCompletion(protocol, code, redirectUrl) {
  setProgress(progressBar, 1);
  setProgressText(progressLabel, "");
  const safeRedirect = redirectUrl && /^https?:\/\//i.test(redirectUrl) ? redirectUrl : null;
  completionScreen(app, { html: protocol.completion_html, code, redirectUrl: safeRedirect });
  if (safeRedirect) setTimeout(() => window.location.assign(safeRedirect), REDIRECT_AFTER_MS);
}

// Before consent there is no session: the device check, then the consent page; "agree" creates
// the session (POST /api/consent), "decline" ends here with nothing stored.
async function enter(state) {
  const { protocol } = state;
  await passDeviceCheck(protocol.device, (problems) => deviceScreen(app, { problems }));
  const choice = await consentScreen(app, {
    html: protocol.consent_html,
    contactHtml: protocol.consent_contact_html,
    ethicsHtml: protocol.consent_ethics_html,
    withdrawHtml: protocol.consent_withdraw_html,
  });
  if (choice === "decline") {
    declinedScreen(app, { html: protocol.declined_html });
    return null;
  }
  waitingScreen(app, { text: "One moment…" });
  const result = await postWithRetry("/api/consent", {});
  if (result.status === 409 && typeof result.data?.detail === "string") {
    // The study was paused or closed while this page was open: the server's polite text.
    errorScreen(app, { text: result.data.detail });
    return null;
  }
  if (!result.ok) throw new Error(`consent refused (${result.status})`);
  return getJson("/api/session");
}

async function boot() {
  let state;
  try {
    state = await getJson("/api/session");
  } catch (error) {
    errorScreen(app, {
      text: error.status === 401
        ? "Your session could not be found. Please open the study link you were given again."
        : "The study could not be loaded. Please check your connection and reload the page.",
    });
    return;
  }
  if (state.protocol && state.protocol.title) document.title = state.protocol.title;
  try {
    if (state.status === "not_started") {
      state = await enter(state);
      if (!state) return;
    }
  } catch (error) {
    console.error(error);
    errorScreen(app, { text: "The study could not be started. Please check your connection and reload the page." });
    return;
  }
  outbox = new Outbox(state.session_id);
  outbox.onChange(({ pending }) => setSaving(savingMark, pending));
  // Exposed for diagnostics and the browser tests (read-only use).
  window.__study = { outbox };
  watchPage(state.protocol);
  setUpPilotBar(state);
  if (state.status === "completed") {
    showCompletion(state.protocol, state.completion_code, state.redirect_url);
    return;
  }
  if (state.status === "withdrawn") {
    errorScreen(app, { text: "This session has been closed. Thank you for your time." });
    return;
  }
  try {
    await runFlow(state);
  } catch (error) {
    console.error(error);
    errorScreen(app, { text: "Something went wrong. Please reload the page; your answers so far are saved." });
  }
}

boot();
