// Draws the solver's preview of one maze under one condition: the visit-probability heatmap as the
// cells' fill, the epsilon-optimal actions as arrows in every open cell, the start and goals, and a
// robot that designer.js moves along a sampled trajectory. Only draws: no timers, no network.
import { cellName, parseCell } from "./layouts.js";

const SVG_NS = "http://www.w3.org/2000/svg";
const WALL = "#555555";
// Expected visits, in discrete steps (white -> blue): a cell visited once per run is the darkest.
const HEAT = [[0, "#ffffff"], [0.05, "#eaf1fa"], [0.2, "#c8dcf0"], [0.4, "#9dc0e4"], [0.7, "#6a9fd4"], [1, "#3d7cc0"]];
const DIRS = { up: [0, -1], down: [0, 1], left: [-1, 0], right: [1, 0] };
const TURNS = { turn_left: "↺", turn_right: "↻" };
const MAX_PX = 260;
const LARGE_CELLS = 2500; // above this (50 x 50), a canvas

function svg(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

export function heatColor(v) {
  let fill = HEAT[0][1];
  for (const [from, color] of HEAT) if (v >= from && v > 0) fill = color;
  return fill;
}

function number(x, digits) {
  return x === null || x === undefined ? "∞" : Number(x).toFixed(digits).replace(/\.?0+$/, "") || "0";
}

// A <figure> for `condition` ({cells, err_p, steps, visits}) on `rows` (the layout, top row first):
// SVG cells with tooltips, or for a large grid one canvas (tens of thousands of SVG elements per
// figure would make the page crawl: 9 s to open a 200 x 200 maze's page, 4 s with the canvas)
// under an SVG layer for the robot and its path.
export function drawCondition(maze, key, rows, stateCondition, state = null) {
  const condition = perCell(stateCondition, state);
  const height = rows.length;
  const width = Math.max(...rows.map((r) => r.length));
  const large = width * height > LARGE_CELLS;
  const size = Math.max(large ? 1 : 3, Math.min(22, Math.floor(MAX_PX / Math.max(width, height))));
  const figure = document.createElement("figure");
  figure.className = "condition";
  figure.dataset.maze = maze;
  figure.dataset.condition = key;
  if (large) {
    const stage = document.createElement("div");
    stage.className = "stage";
    stage.append(drawCanvas(rows, condition, size, width, height));
    const layer = svg("svg", { width: width * size, height: height * size, class: "layer", "aria-hidden": "true" }, stage);
    pathAndRobot(layer, size);
    figure.append(stage);
    return caption(figure, key, condition, height, size);
  }
  const root = svg("svg", {
    width: width * size, height: height * size, viewBox: `0 0 ${width * size} ${height * size}`,
    class: "preview-maze", role: "img", "aria-label": `${maze} under ${key}: arrows and expected visits`,
  });
  const visits = condition.visits || {};
  const cells = condition.cells || {};
  rows.forEach((row, i) => {
    [...row].forEach((ch, x) => {
      const name = cellName(x, i, height);
      const v = visits[name] || 0;
      const r = svg("rect", {
        x: x * size, y: i * size, width: size, height: size,
        fill: ch === "#" ? WALL : heatColor(v), stroke: "#cccccc", "stroke-width": size > 8 ? 0.4 : 0,
        "data-cell": name, "data-visits": v,
      }, root);
      if (ch === "#") return;
      const t = svg("title", {}, r);
      t.textContent = `${name}: ${number(v, 3)} expected visits; ${(cells[name] || []).join(", ") || "no action"}`;
      if (ch === "G" || ch === "S" || ch === "F" || ch === "W") {
        svg("rect", { x: x * size + 1, y: i * size + 1, width: size - 2, height: size - 2, fill: "none", stroke: ch === "S" ? "#1a7f37" : "#b38f00", "stroke-width": 1.5, "pointer-events": "none" }, root);
      }
    });
  });
  // Arrows: one short stroke with a head per epsilon-optimal action, from the cell's centre.
  const arrows = svg("g", { class: "arrows", stroke: "#222222", fill: "#222222", "stroke-width": Math.max(1, size / 14), "pointer-events": "none" }, root);
  for (const [name, actions] of Object.entries(cells)) {
    const at = parseCell(name);
    if (!at) continue;
    const cx = (at.x + 0.5) * size;
    const cy = (height - 1 - at.y + 0.5) * size;
    const g = svg("g", { "data-cell": name, "data-actions": [...actions].sort().join(",") }, arrows);
    if (size < 8) continue; // too small to read: the data stays for the tests and the tooltip
    for (const a of actions) {
      if (TURNS[a]) {
        const t = svg("text", { x: cx + (a === "turn_left" ? -0.22 : 0.22) * size, y: cy, "text-anchor": "middle", "dominant-baseline": "central", "font-size": size * 0.45, stroke: "none" }, g);
        t.textContent = TURNS[a];
        continue;
      }
      if (!DIRS[a]) continue;
      const [dx, dy] = DIRS[a];
      const len = size * 0.36;
      const [ex, ey] = [cx + dx * len, cy + dy * len];
      svg("line", { x1: cx, y1: cy, x2: ex, y2: ey }, g);
      const h = size * 0.14;
      const [px, py] = [-dy, dx];
      svg("polygon", { points: `${ex + dx * h},${ey + dy * h} ${ex + px * h},${ey + py * h} ${ex - px * h},${ey - py * h}` }, g);
    }
  }
  pathAndRobot(root, size);
  figure.append(root);
  return caption(figure, key, condition, height, size);
}

function pathAndRobot(root, size) {
  svg("polyline", { class: "path", fill: "none", stroke: "#d55e00", "stroke-width": Math.max(1.5, size / 8), "stroke-opacity": 0.8, points: "", "pointer-events": "none" }, root);
  svg("circle", { class: "robot", r: Math.max(2, size * 0.3), fill: "#d55e00", stroke: "#ffffff", visibility: "hidden", "data-role": "robot" }, root);
}

// The state suffixes of a grid whose solver states are more than a cell ("B8:full", "B10:N":
// the firefighter's tank, the oriented robot's heading), in their first order; [] for a maze.
export function stateSuffixes(condition) {
  const seen = new Set();
  for (const key of Object.keys(condition.cells || {})) {
    const at = key.indexOf(":");
    if (at > 0) seen.add(key.slice(at + 1));
  }
  return [...seen];
}

const HEADING_MOVE = { N: "up", E: "right", S: "down", W: "left" };

// The condition per cell: visits summed over a cell's states (the expected visits of the cell),
// and the actions of its `state` (an oriented robot's forward drawn as a move of that heading).
function perCell(condition, state) {
  const visits = {};
  const cells = {};
  for (const [key, v] of Object.entries(condition.visits || {})) {
    const cell = key.split(":")[0];
    visits[cell] = (visits[cell] || 0) + v;
  }
  for (const [key, actions] of Object.entries(condition.cells || {})) {
    const [cell, suffix] = key.split(":");
    if ((suffix ?? null) !== state) continue;
    cells[cell] = actions.map((a) => (a === "forward" && HEADING_MOVE[suffix] ? HEADING_MOVE[suffix] : a));
  }
  return { ...condition, visits, cells };
}

function drawCanvas(rows, condition, size, width, height) {
  const canvas = document.createElement("canvas");
  canvas.width = width * size;
  canvas.height = height * size;
  canvas.setAttribute("role", "img");
  canvas.setAttribute("aria-label", "expected visits per cell (arrows too small to draw)");
  const ctx = canvas.getContext("2d");
  const visits = condition.visits || {};
  rows.forEach((row, i) => {
    [...row].forEach((ch, x) => {
      ctx.fillStyle = ch === "#" ? WALL : heatColor(visits[cellName(x, i, height)] || 0);
      ctx.fillRect(x * size, i * size, size, size);
    });
  });
  return canvas;
}

function caption(figure, key, condition, height, size) {
  const caption = document.createElement("figcaption");
  const label = document.createElement("b");
  label.textContent = key;
  const facts = document.createElement("span");
  facts.dataset.testid = "facts";
  facts.textContent = ` err_p ${number(condition.err_p, 3)} · steps ${number(condition.steps, 2)}`;
  caption.append(label, facts);
  figure.append(caption);
  figure.dataset.height = String(height);
  figure.dataset.size = String(size);
  return figure;
}

// The robot at step k of `cells` (the trajectory's cells), its path so far drawn behind it.
export function showRobot(figure, cells, k) {
  const size = Number(figure.dataset.size);
  const height = Number(figure.dataset.height);
  const centre = (name) => {
    const at = parseCell(name);
    return at ? [(at.x + 0.5) * size, (height - 1 - at.y + 0.5) * size] : [0, 0];
  };
  const robot = figure.querySelector("[data-role=robot]");
  const [x, y] = centre(cells[k]);
  robot.setAttribute("cx", x);
  robot.setAttribute("cy", y);
  robot.setAttribute("visibility", "visible");
  robot.dataset.cell = cells[k];
  figure.querySelector("polyline.path").setAttribute("points", cells.slice(0, k + 1).map((c) => centre(c).join(",")).join(" "));
}
