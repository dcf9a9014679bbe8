// Draws the maze and the robot. Pure DOM: no timers, no network, no clocks. The caller decides
// *when* a change is made (task.js/input.js do it inside a requestAnimationFrame callback, so the
// change is painted in that very frame).

const CELL_CLASS = {
  "#": "cell-wall",
  ".": "cell-floor",
  "~": "cell-slippery",
  G: "cell-goal",
  S: "cell-start",
  F: "cell-fire",
  W: "cell-water",
};

// A state key is "C3" (maze), "C3:full" / "C3:empty" (firefighter tank) or "C3:N" (oriented
// heading, N E S W): docs/api.md. Returns what the robot shows beside its cell.
export function robotState(kind, stateKey) {
  const suffix = typeof stateKey === "string" && stateKey.includes(":") ? stateKey.split(":")[1] : null;
  if (kind === "firefighter") return { tank: suffix === "full" ? "full" : "empty" };
  if (kind === "oriented") return { heading: ["N", "E", "S", "W"].includes(suffix) ? suffix : "N" };
  return {};
}

// Paper cell names: column letters from the left (A, B, … AA), row number from the BOTTOM, 0-based
// (solver/grid.py). "C1" is column 2, one row above the bottom row.
export function columnLetters(x) {
  let letters = "";
  let n = x + 1;
  while (n > 0) {
    const r = (n - 1) % 26;
    letters = String.fromCharCode(65 + r) + letters;
    n = Math.floor((n - 1) / 26);
  }
  return letters;
}

export function cellName(x, yFromBottom) {
  return `${columnLetters(x)}${yFromBottom}`;
}

export function clear(root) {
  while (root.firstChild) root.removeChild(root.firstChild);
}

export function element(tag, { className, text, testid, attrs } = {}, children = []) {
  const el = document.createElement(tag);
  if (className) el.className = className;
  if (text !== undefined && text !== null) el.textContent = String(text);
  if (testid) el.dataset.testid = testid;
  if (attrs) for (const [name, value] of Object.entries(attrs)) el.setAttribute(name, value);
  for (const child of children) if (child) el.appendChild(child);
  return el;
}

// The key echo shows the arrow pressed: the oriented robot's answers are its ↑ ← → keys.
const ARROW_GLYPHS = { up: "↑", down: "↓", left: "←", right: "→", forward: "↑", turn_left: "←", turn_right: "→" };

// Builds the maze of one trial inside root; returns the handle the task uses to change it.
export function drawMaze(root, { layout, robotColor, robotMarker, floorColor, goalColor, phase, block, maze, mazePosition, kind = "maze" }) {
  clear(root);
  const height = layout.length;
  const width = Math.max(...layout.map((row) => row.length));
  const grid = element("div", { className: "maze", testid: "maze" });
  grid.dataset.phase = phase;
  grid.dataset.block = String(block);
  grid.dataset.maze = maze;
  grid.dataset.mazePosition = String(mazePosition);
  grid.dataset.kind = kind;
  grid.setAttribute("role", "img");
  grid.setAttribute("aria-label", `maze ${maze}`);
  // CSSOM custom properties, not a style attribute: allowed under a strict CSP.
  grid.style.setProperty("--maze-columns", String(width));
  grid.style.setProperty("--maze-rows", String(height));
  grid.style.setProperty("--robot-color", robotColor);
  if (floorColor) grid.style.setProperty("--floor", floorColor);
  if (goalColor) grid.style.setProperty("--goal", goalColor);

  const cells = new Map();
  layout.forEach((row, rowIndex) => {
    const y = height - 1 - rowIndex;
    for (let x = 0; x < width; x += 1) {
      const ch = row[x] ?? "#";
      const cell = element("div", { className: `cell ${CELL_CLASS[ch] ?? "cell-floor"}` });
      const name = cellName(x, y);
      cell.dataset.cell = name;
      cells.set(name, cell);
      grid.appendChild(cell);
    }
  });
  // A new robot element at each move, not the same one moved: a node that changes place is a
  // layout shift (Layout Instability API), one inserted in its new cell is not. The oriented
  // robot points where it faces; the firefighter robot carries a drop when its tank is full.
  const makeRobot = () => {
    const made = element("div", { className: "robot", testid: "robot", text: robotMarker || "", attrs: { "aria-hidden": "true" } });
    if (kind === "oriented") made.appendChild(element("span", { className: "robot-heading" }));
    if (kind === "firefighter") made.appendChild(element("span", { className: "robot-tank" }));
    return made;
  };
  let robot = null;
  // Reserved places (their size never changes, so nothing moves during a maze): the chosen arrow
  // for a moment after each press, and the calm note while a move is late.
  const keyEcho = element("span", { className: "key-echo", testid: "key-echo", attrs: { "aria-hidden": "true" } });
  const late = element("p", {
    className: "late-note",
    testid: "late",
    text: "Waiting for the connection… your answer is kept, and the task goes on by itself.",
    attrs: { role: "status" },
  });
  late.classList.add("is-hidden");
  const stage = element("div", { className: "maze-stage" }, [grid, keyEcho]);
  root.appendChild(stage);
  root.appendChild(mazeCaption(layout, kind));
  root.appendChild(late);

  return {
    element: grid,
    // Moves the robot (and turns it, fills or empties its tank: state is the trial's state key)
    // and updates the test hooks of docs/api.md / issue 2.
    showRobot(cell, step, state = null) {
      const target = cells.get(cell);
      if (!target) throw new Error(`render: cell ${cell} is not in maze ${maze}`);
      if (robot) robot.remove();
      robot = makeRobot();
      target.appendChild(robot);
      grid.dataset.robotCell = cell;
      grid.dataset.step = String(step);
      const shown = robotState(kind, state);
      if (shown.heading) {
        robot.dataset.heading = shown.heading;
        grid.dataset.robotHeading = shown.heading;
      }
      if (shown.tank) {
        robot.dataset.tank = shown.tank;
        grid.dataset.robotTank = shown.tank;
      }
    },
    setAwaiting(awaiting) {
      if (awaiting) grid.dataset.awaiting = "true";
      else delete grid.dataset.awaiting;
    },
    setLate(isLate) {
      late.classList.toggle("is-hidden", !isLate);
      if (isLate) grid.dataset.late = "true";
      else delete grid.dataset.late;
    },
    showKey(key) {
      keyEcho.textContent = key ? ARROW_GLYPHS[key] : "";
      if (key) keyEcho.dataset.key = key;
      else delete keyEcho.dataset.key;
    },
    setFeedback(kind) {
      grid.classList.remove("feedback-correct", "feedback-wrong");
      if (kind) grid.classList.add(`feedback-${kind}`);
    },
    markDone() {
      delete grid.dataset.awaiting;
      grid.dataset.done = "true";
    },
  };
}

// The reminder under every maze: what to do, and what the colored cells and the robot's marks mean.
function mazeCaption(layout, kind) {
  const ask = kind === "oriented"
    ? "What will the robot do next? \u2191 forward, \u2190 turn left, \u2192 turn right."
    : "Where will the robot move next? Press an arrow key.";
  const items = [element("span", { text: ask })];
  const has = (ch) => layout.some((row) => row.includes(ch));
  if (has("G")) items.push(element("span", { className: "legend legend-goal", text: "goal" }));
  if (has("F")) items.push(element("span", { className: "legend legend-fire", text: "fire" }));
  if (has("W")) items.push(element("span", { className: "legend legend-water", text: "water source" }));
  if (kind === "firefighter") {
    items.push(element("span", { className: "legend legend-tank", text: "drop on the robot: its tank is full" }));
  }
  if (kind === "oriented") {
    items.push(element("span", { className: "legend legend-heading", text: "the white arrowhead shows where the robot faces" }));
  }
  if (has("~")) {
    items.push(element("span", { className: "legend legend-slippery", text: "slippery: the robot may slide two cells" }));
  }
  return element("p", { className: "maze-caption", testid: "maze-caption" }, items);
}

export function setProgress(bar, fraction) {
  const percent = Math.max(0, Math.min(100, Math.round(fraction * 100)));
  bar.setAttribute("aria-valuenow", String(percent));
  const fill = bar.querySelector(".progress-fill");
  if (fill) fill.style.width = `${percent}%`;
}

// visibility, not display: the mark keeps its place, so the header never reflows.
export function setSaving(mark, pending) {
  mark.classList.toggle("is-hidden", pending === 0);
}

export function setProgressText(label, text) {
  label.textContent = text;
}
