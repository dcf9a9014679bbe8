// The participant page's replay: each trajectory step by step on its maze (the robot's cell and
// move, the key pressed, correct or not, the RT, early presses), with play / pause / step
// controls, and a time line of key presses and page events on the page's clock. Reads
// /api/admin/sessions/{id}.json; builds SVG with attributes only (the page's CSP has no inline
// styles) and text with textContent only.

import { columnLetters, parseCell } from "./layouts.js";

const SVG_NS = "http://www.w3.org/2000/svg";
const CELL = 30;
const MARGIN = 18; // room for the column letters and row numbers
const ARROWS = { up: "↑", down: "↓", left: "←", right: "→" };
const DELTA = { up: [0, -1], down: [0, 1], left: [-1, 0], right: [1, 0] }; // screen x, y
const FLOOR = { "#": "#555555", "~": "#cfe0ee", G: "#fff3b0", F: "#f6c4a8", W: "#c6dcf5" };
const EVENT_FILL = {
  blur: "#b35900", visibility_hidden: "#6b3a00", focus: "#9a9a9a", visibility_visible: "#9a9a9a",
  reload: "#000000", early_press: "#6a3d9a", fullscreen_exit: "#8c2d04", offline: "#444444",
};
const TIMELINE_W = 900;

function svg(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

function titled(node, text) {
  const t = svg("title", {}, node);
  t.textContent = text;
  return node;
}

function actionText(a) {
  return a ? `${ARROWS[a] || ""} ${a}`.trim() : "–";
}

class Replay {
  constructor(root, data) {
    this.root = root;
    this.data = data;
    this.trial = null;
    this.k = 0; // position: the robot is at cells[k]; step k is the prediction made there
    this.timer = null;
    this.q = (role) => root.querySelector(`[data-role="${role}"]`);
    this.info = (id) => root.querySelector(`[data-testid="replay-${id}"]`);
  }

  start() {
    const select = this.q("trial");
    select.addEventListener("change", () => this.show(Number(select.value)));
    this.q("first").addEventListener("click", () => this.go(0));
    this.q("back").addEventListener("click", () => this.go(this.k - 1));
    this.q("next").addEventListener("click", () => this.go(this.k + 1));
    this.q("last").addEventListener("click", () => this.go(this.trial.moves));
    this.q("play").addEventListener("click", () => (this.timer ? this.pause() : this.play()));
    this.root.addEventListener("keydown", (event) => {
      if (event.target.tagName === "SELECT") return;
      if (event.key === "ArrowRight") { this.go(this.k + 1); event.preventDefault(); }
      if (event.key === "ArrowLeft") { this.go(this.k - 1); event.preventDefault(); }
    });
    for (const row of document.querySelectorAll("[data-testid=trials] tr[data-trial]")) {
      row.addEventListener("click", () => {
        select.value = row.dataset.trial;
        this.show(Number(row.dataset.trial));
      });
    }
    const firstTest = this.data.trials.findIndex((t) => t.phase === "test");
    const initial = firstTest >= 0 ? firstTest : 0;
    select.value = String(initial);
    this.show(initial);
  }

  show(index) {
    this.pause();
    this.trial = this.data.trials[index] || null;
    this.root.dataset.trial = String(index);
    if (!this.trial) {
      this.q("status").textContent = "This session has no trajectory.";
      return;
    }
    this.steps = new Map(this.trial.steps.map((s) => [s.step, s]));
    this.drawMaze();
    this.drawTimeline();
    this.go(0);
  }

  go(k) {
    if (!this.trial) return;
    this.k = Math.max(0, Math.min(this.trial.moves, k));
    this.render();
  }

  play() {
    if (!this.trial) return;
    if (this.k >= this.trial.moves) this.go(0);
    this.q("play").textContent = "❚❚ pause";
    this.q("play").setAttribute("aria-label", "pause");
    this.root.dataset.playing = "1";
    const tick = () => {
      if (this.k >= this.trial.moves) { this.pause(); return; }
      this.go(this.k + 1);
      this.timer = setTimeout(tick, this.delay());
    };
    this.timer = setTimeout(tick, this.delay());
  }

  pause() {
    if (this.timer) clearTimeout(this.timer);
    this.timer = null;
    delete this.root.dataset.playing;
    const button = this.q("play");
    button.textContent = "▶ play";
    button.setAttribute("aria-label", "play");
  }

  // The wait before the next step: the chosen speed, or the participant's own pace ("real
  // time": the time between this key press and the next, at most 5 s).
  delay() {
    const ms = Number(this.q("speed").value);
    if (ms > 0) return ms;
    const here = this.steps.get(this.k);
    const next = this.steps.get(this.k + 1);
    if (here && next && here.t_key_ms !== null && next.t_key_ms !== null) {
      return Math.max(50, Math.min(5000, next.t_key_ms - here.t_key_ms));
    }
    return 500;
  }

  // The screen position of a cell's centre.
  xy(name) {
    const c = parseCell(name);
    if (!c || !this.trial.layout) return null;
    const height = this.trial.layout.length;
    return [MARGIN + (c.x + 0.5) * CELL, MARGIN + (height - 1 - c.y + 0.5) * CELL];
  }

  drawMaze() {
    const holder = this.q("maze");
    const { layout } = this.trial;
    if (!layout) {
      holder.textContent = "The layout of this maze is not known to this server.";
      return;
    }
    const height = layout.length;
    const width = Math.max(...layout.map((r) => r.length));
    const root = svg("svg", {
      xmlns: SVG_NS, class: "replay-maze", viewBox: `0 0 ${MARGIN + width * CELL + 2} ${MARGIN + height * CELL + 2}`,
      width: MARGIN + width * CELL + 2, height: MARGIN + height * CELL + 2, role: "img",
      "font-family": "sans-serif",
    });
    titled(root, `${this.trial.maze}: the robot's path and the keys pressed`);
    layout.forEach((line, i) => {
      const row = height - 1 - i;
      svg("text", { x: 2, y: MARGIN + (i + 0.5) * CELL + 4, "font-size": 9, fill: "#666" }, root).textContent = String(row);
      [...line].forEach((ch, x) => {
        const name = `${columnLetters(x)}${row}`;
        const rect = svg("rect", {
          x: MARGIN + x * CELL, y: MARGIN + i * CELL, width: CELL, height: CELL,
          fill: FLOOR[ch] || "#faf8f2", stroke: "#d0d0d0", "stroke-width": 0.5, "data-cell": name,
        }, root);
        if (ch !== "#") titled(rect, name + (ch === "~" ? " (slippery)" : ch === "G" ? " (goal)" : ""));
        if (ch === "S") svg("circle", { cx: MARGIN + (x + 0.5) * CELL, cy: MARGIN + (i + 0.5) * CELL, r: CELL / 2 - 3, fill: "none", stroke: "#333" }, root);
      });
    });
    for (let x = 0; x < width; x += 1) {
      svg("text", { x: MARGIN + (x + 0.5) * CELL, y: 12, "font-size": 9, fill: "#666", "text-anchor": "middle" }, root).textContent = columnLetters(x);
    }
    this.trail = svg("polyline", { points: "", fill: "none", stroke: "#888", "stroke-width": 2, "stroke-dasharray": "3 3" }, root);
    this.marks = svg("g", { class: "marks" }, root);
    this.moveArrow = svg("line", { stroke: "#222", "stroke-width": 3, "data-role": "move-arrow" }, root);
    this.keyArrow = svg("line", { stroke: "#222", "stroke-width": 2, "stroke-dasharray": "4 3", "data-role": "key-arrow" }, root);
    const color = this.data.colors[this.trial.robot_color] || "#1f77b4";
    this.robot = svg("circle", { r: CELL / 2 - 5, fill: color, stroke: "#000", "stroke-width": 1.5, "data-role": "robot" }, root);
    holder.replaceChildren(root);
  }

  drawTimeline() {
    const holder = this.q("timeline");
    const steps = this.trial.steps.filter((s) => s.t_key_ms !== null);
    const timed = this.trial.events.filter((e) => e.t_ms !== null).map((e) => e.t_ms);
    const end = Math.max(1000, ...steps.map((s) => s.t_key_ms), ...timed);
    const left = 110;
    const w = TIMELINE_W - left - 10;
    const x = (t) => left + (w * Math.max(0, t)) / end;
    const root = svg("svg", { xmlns: SVG_NS, class: "timeline", viewBox: `0 0 ${TIMELINE_W} 96`, width: TIMELINE_W, height: 96, role: "img", "font-family": "sans-serif" });
    titled(root, "Time line: key presses (green correct, red wrong) and page events");
    svg("text", { x: 0, y: 30, "font-size": 10 }, root).textContent = "key presses";
    svg("text", { x: 0, y: 56, "font-size": 10 }, root).textContent = "page events";
    svg("text", { x: 0, y: 76, "font-size": 10 }, root).textContent = "(time unknown)";
    this.band = svg("rect", { y: 14, height: 70, fill: "#e8eefc", "data-role": "current" }, root);
    const ticks = Math.min(10, Math.max(1, Math.floor(end / 1000)));
    for (let i = 0; i <= ticks; i += 1) {
      const t = (end * i) / ticks;
      svg("line", { x1: x(t), x2: x(t), y1: 14, y2: 84, stroke: "#eee" }, root);
      svg("text", { x: x(t), y: 94, "font-size": 9, "text-anchor": "middle" }, root).textContent = `${(t / 1000).toFixed(1)} s`;
    }
    for (const s of steps) {
      if (s.t_onset_ms !== null) svg("line", { x1: x(s.t_onset_ms), x2: x(s.t_key_ms), y1: 26, y2: 26, stroke: "#bbb", "stroke-width": 3 }, root);
      const tick = svg("rect", {
        x: x(s.t_key_ms) - 1.5, y: 18, width: 3, height: 16, fill: s.correct ? "#1a7f37" : "#c62828",
        "data-step": s.step, class: "press",
      }, root);
      titled(tick, `step ${s.step}: ${s.predicted_action} (robot ${s.robot_action}), ${s.correct ? "correct" : "wrong"}, RT ${s.rt_ms.toFixed(0)} ms`);
      tick.addEventListener("click", () => this.go(s.step));
    }
    for (const e of this.trial.events) {
      const known = e.t_ms !== null;
      const anchor = known ? e.t_ms : (this.steps.get(e.at_step)?.t_key_ms ?? end);
      const cx = x(anchor);
      const cy = known ? 52 : 72;
      const mark = svg("path", {
        d: `M ${cx} ${cy - 6} L ${cx + 5} ${cy + 4} L ${cx - 5} ${cy + 4} Z`,
        fill: known ? EVENT_FILL[e.kind] || "#555" : "none", stroke: EVENT_FILL[e.kind] || "#555",
        class: "event", "data-kind": e.kind, "data-step": e.at_step ?? "",
      }, root);
      titled(mark, `${e.kind}${e.detail ? `: ${e.detail}` : ""} (step ${e.at_step ?? "after the last"}${known ? `, ${(e.t_ms / 1000).toFixed(2)} s` : ", another page load: time unknown"})`);
    }
    this.timelineX = x;
    holder.replaceChildren(root);
  }

  render() {
    const t = this.trial;
    const k = this.k;
    const s = k < t.moves ? this.steps.get(k) : undefined;
    const at = t.cells[k];
    this.root.dataset.step = String(k);
    this.info("step").textContent = k < t.moves ? `${k} of ${t.moves - 1}` : `end (${t.moves} moves)`;
    this.info("cell").textContent = at || "–";
    this.info("move").textContent = k < t.moves ? actionText(t.actions[k]) : "– (at the goal)";
    this.info("key").textContent = s ? actionText(s.predicted_action) : k < t.moves ? "no prediction stored" : "–";
    const verdict = this.info("correct");
    verdict.textContent = s ? (s.correct ? "✓ correct" : "✗ wrong") : "–";
    verdict.className = s ? (s.correct ? "ok" : "bad") : "";
    this.info("rt").textContent = s ? `${s.rt_ms.toFixed(1)} ms${k === 0 ? " (first response: not analysed)" : ""}` : "–";
    this.info("early").textContent = s ? String(s.early_presses) : "–";
    const here = t.events.filter((e) => e.at_step === k);
    this.info("events").textContent = here.length ? here.map((e) => e.kind).join(", ") : "none";
    this.q("status").textContent = `${t.maze} · ${t.label} · ${t.answered} of ${t.moves} predictions stored`;
    this.drawPosition(k, s);
    if (this.band) {
      const step = this.steps.get(k);
      const prev = this.steps.get(k - 1);
      if (step && step.t_key_ms !== null) {
        const from = prev && prev.t_key_ms !== null ? prev.t_key_ms : (step.t_onset_ms ?? 0);
        this.band.setAttribute("x", this.timelineX(from));
        this.band.setAttribute("width", Math.max(3, this.timelineX(step.t_key_ms) - this.timelineX(from)));
      } else {
        this.band.setAttribute("width", 0);
      }
    }
  }

  drawPosition(k, s) {
    const t = this.trial;
    const here = this.xy(t.cells[k]);
    if (!here || !this.robot) return;
    const path = t.cells.slice(0, k + 1).map((c) => this.xy(c)).filter(Boolean);
    this.trail.setAttribute("points", path.map(([x, y]) => `${x},${y}`).join(" "));
    this.robot.setAttribute("cx", here[0]);
    this.robot.setAttribute("cy", here[1]);
    // The robot's move (solid) and the key pressed (dashed), side by side when they agree.
    const arrow = (line, action, length, shift) => {
      const d = DELTA[action];
      if (!d) { line.setAttribute("visibility", "hidden"); return; }
      const [ox, oy] = [-d[1] * shift, d[0] * shift];
      line.setAttribute("visibility", "visible");
      line.setAttribute("x1", here[0] + d[0] * (CELL / 2 - 4) + ox);
      line.setAttribute("y1", here[1] + d[1] * (CELL / 2 - 4) + oy);
      line.setAttribute("x2", here[0] + d[0] * length + ox);
      line.setAttribute("y2", here[1] + d[1] * length + oy);
    };
    arrow(this.moveArrow, k < t.moves ? t.actions[k] : null, CELL, -3);
    arrow(this.keyArrow, s ? s.predicted_action : null, CELL * 0.85, 3);
    this.keyArrow.setAttribute("stroke", s && !s.correct ? "#c62828" : "#1a7f37");
    // Every wrong prediction so far, marked in its cell.
    this.marks.replaceChildren();
    for (let i = 0; i <= Math.min(k, t.moves - 1); i += 1) {
      const step = this.steps.get(i);
      const p = this.xy(t.cells[i]);
      if (step && !step.correct && p && i !== k) {
        svg("text", { x: p[0] - 4, y: p[1] + 4, "font-size": 11, fill: "#c62828", "data-role": "miss" }, this.marks).textContent = "✗";
      }
    }
  }
}

async function main() {
  const root = document.getElementById("replay");
  if (!root) return;
  const status = root.querySelector("[data-role=status]");
  try {
    const resp = await fetch(root.dataset.src, { credentials: "same-origin", headers: { Accept: "application/json" } });
    if (!resp.ok) throw new Error(`the server answered ${resp.status}`);
    const replay = new Replay(root, await resp.json());
    replay.start();
    root.dataset.ready = "1";
  } catch (err) {
    status.textContent = `Could not load the replay (${err.message}).`;
    status.classList.add("error");
  }
}

main();
