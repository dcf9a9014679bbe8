// The designer's maze editor: one layout as a grid of SVG cells to paint with the chosen character
// (click, drag, or the keyboard: arrows move the cursor, Space or Enter paints). It only draws and
// reports: a stroke calls onPaint(layout, changedRows) and designer.js rewrites those lines of the
// text. Builds SVG with attributes only (the page's CSP has no inline styles).
import { cellName, PALETTE, paint } from "./layouts.js";

const SVG_NS = "http://www.w3.org/2000/svg";
export const FILL = { "#": "#555555", ".": "#ffffff", "~": "#cfe0ee", G: "#fff3b0", S: "#d8f0d8", F: "#f6c4a8", W: "#c6dcf5" };
const MAX_PX = 520; // the pane's width at 1280 px
const NAMES = Object.fromEntries(Object.values(PALETTE).flat());

function svg(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

export function cellSize(width, height) {
  return Math.max(4, Math.min(28, Math.floor(MAX_PX / Math.max(width, height, 1))));
}

export class MazeEditor {
  constructor(holder, { editable, onPaint, tool }) {
    this.holder = holder;
    this.editable = editable;
    this.onPaint = onPaint;
    this.tool = tool; // () -> the character to paint
    this.layout = null;
    this.cursor = { i: 1, x: 1 };
    this.painting = false;
    window.addEventListener("pointerup", () => { this.painting = false; });
  }

  // Draws `layout` ({name, kind, rows}); keeps the cursor where it was when the size allows.
  show(layout) {
    this.layout = { ...layout, rows: [...layout.rows] };
    const rows = this.layout.rows;
    const height = rows.length;
    const width = Math.max(0, ...rows.map((r) => r.length));
    const size = cellSize(width, height);
    this.size = size;
    const root = svg("svg", {
      width: width * size, height: height * size, viewBox: `0 0 ${width * size} ${height * size}`,
      class: "maze-editor", role: "grid", tabindex: this.editable ? 0 : -1,
      "aria-label": `maze ${layout.name}: ${this.editable ? "arrow keys move, Space paints" : "read only"}`,
      "data-testid": "maze-grid", "data-maze": layout.name,
    });
    this.rects = rows.map((row, i) => [...row].map((ch, x) => {
      const r = svg("rect", {
        x: x * size, y: i * size, width: size, height: size, fill: FILL[ch] || "#ff00ff",
        stroke: "#bbbbbb", "stroke-width": size > 8 ? 0.5 : 0, "data-cell": cellName(x, i, height),
        "data-i": i, "data-x": x, "data-ch": ch,
      }, root);
      const t = svg("title", {}, r);
      t.textContent = `${cellName(x, i, height)}: ${NAMES[ch] || ch}`;
      if (ch === "S" || ch === "G" || ch === "F" || ch === "W") this.mark(root, x, i, ch);
      return r;
    }));
    this.cursorRect = svg("rect", { width: size, height: size, fill: "none", stroke: "#1a4fa0", "stroke-width": 2, class: "cursor", "pointer-events": "none" }, root);
    this.cursor.i = Math.min(this.cursor.i, height - 1);
    this.cursor.x = Math.min(this.cursor.x, width - 1);
    this.moveCursor(0, 0);
    if (this.editable) this.listen(root);
    const hadFocus = this.svg && document.activeElement === this.svg;
    this.holder.replaceChildren(root);
    this.svg = root;
    if (hadFocus) root.focus(); // a key-painted cell redraws the grid: the keyboard stays on it
  }

  // Redraws the cells of `changed` rows from this.layout.rows (a stroke just painted them): a
  // 200 x 200 grid is not rebuilt for each painted cell.
  redrawRows(changed) {
    const height = this.layout.rows.length;
    for (const i of changed) {
      [...this.layout.rows[i]].forEach((ch, x) => {
        const r = this.rects[i] && this.rects[i][x];
        if (!r || r.dataset.ch === ch) return;
        r.dataset.ch = ch;
        r.setAttribute("fill", FILL[ch] || "#ff00ff");
        r.firstChild.textContent = `${cellName(x, i, height)}: ${NAMES[ch] || ch}`;
        const old = this.svg.querySelector(`text[data-mark="${x},${i}"]`);
        if (old) old.remove();
        if ("SGFW".includes(ch)) this.mark(this.svg, x, i, ch);
      });
    }
    this.svg.append(this.cursorRect); // the cursor stays on top of a new mark
  }

  mark(root, x, i, ch) {
    if (this.size < 10) return;
    const t = svg("text", {
      x: (x + 0.5) * this.size, y: (i + 0.5) * this.size, "text-anchor": "middle", "dominant-baseline": "central",
      "font-size": this.size * 0.6, "pointer-events": "none", "data-mark": `${x},${i}`,
    }, root);
    t.textContent = ch;
  }

  moveCursor(di, dx) {
    const rows = this.layout.rows;
    this.cursor.i = Math.max(0, Math.min(rows.length - 1, this.cursor.i + di));
    this.cursor.x = Math.max(0, Math.min((rows[0] || "").length - 1, this.cursor.x + dx));
    this.cursorRect.setAttribute("x", this.cursor.x * this.size);
    this.cursorRect.setAttribute("y", this.cursor.i * this.size);
    this.cursorRect.setAttribute("visibility", this.editable ? "visible" : "hidden");
  }

  paintAt(i, x) {
    const ch = this.tool();
    const changed = paint(this.layout.rows, i, x, ch);
    if (!changed.length) return;
    this.onPaint(this.layout, changed);
  }

  listen(root) {
    const target = (event) => event.target.closest && event.target.closest("rect[data-cell]");
    root.addEventListener("pointerdown", (event) => {
      const r = target(event);
      if (!r) return;
      event.preventDefault();
      root.focus();
      this.painting = true;
      this.cursor = { i: Number(r.dataset.i), x: Number(r.dataset.x) };
      this.moveCursor(0, 0);
      this.paintAt(this.cursor.i, this.cursor.x);
    });
    root.addEventListener("pointerover", (event) => {
      const r = target(event);
      if (!r || !this.painting || !(event.buttons & 1)) return;
      this.paintAt(Number(r.dataset.i), Number(r.dataset.x));
    });
    root.addEventListener("keydown", (event) => {
      const moves = { ArrowUp: [-1, 0], ArrowDown: [1, 0], ArrowLeft: [0, -1], ArrowRight: [0, 1] };
      if (moves[event.key]) {
        this.moveCursor(...moves[event.key]);
        event.preventDefault();
      } else if (event.key === " " || event.key === "Enter") {
        this.paintAt(this.cursor.i, this.cursor.x);
        event.preventDefault();
      }
    });
  }
}
