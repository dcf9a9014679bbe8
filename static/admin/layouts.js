// A config text's maze layouts, found by the lines that hold them: every [mazes.X],
// [firefighter.X], [oriented.X] table's `layout = '''…'''` (or """…""") and [study.practice]'s own
// layout, with the text line of each row, so the maze editor can rewrite exactly those lines and
// redraw when they change. Counts rows as the server's layout parser does (blank lines at both ends
// skipped). Pure functions: no DOM, no network.

const HEADER = /^\s*\[\[?\s*([^\[\]]+?)\s*\]\]?\s*(#.*)?$/;
const LAYOUT_KEY = /^\s*layout\s*=\s*('''|""")(.*)$/;
const MAZE_KEY = /^\s*maze\s*=\s*["']([^"']*)["']/;
const GRID_TABLE = /^(mazes|firefighter|oriented)\.("?)([^".]+)\2$/;
const KIND = { mazes: "maze", firefighter: "firefighter", oriented: "oriented" };

// [{name, kind, table, rows: [string], lines: [text line index of each row], tails: [text after the
// row on its line (a closing delimiter), or ""]}], in the order of the text.
export function findLayouts(text) {
  const lines = text.split("\n");
  const out = [];
  let table = "";
  let practiceName = null;
  let practiceLayout = null;
  for (let i = 0; i < lines.length; i++) {
    const header = HEADER.exec(lines[i]);
    if (header) { table = header[1].replace(/\s+/g, ""); continue; }
    if (table === "study.practice") {
      const m = MAZE_KEY.exec(lines[i]);
      if (m) practiceName = m[1];
    }
    const key = LAYOUT_KEY.exec(lines[i]);
    if (!key) continue;
    const grid = GRID_TABLE.exec(table);
    if (!grid && table !== "study.practice") continue;
    const [delim, rest] = [key[1], key[2]];
    const found = { table, rows: [], lines: [], tails: [] };
    const take = (lineIndex, content) => {
      const at = content.indexOf(delim);
      const row = at >= 0 ? content.slice(0, at) : content;
      found.rows.push(row.replace(/\s+$/, ""));
      found.lines.push(lineIndex);
      found.tails.push(at >= 0 ? content.slice(at) : "");
      return at >= 0;
    };
    let closed = rest.trim() ? take(i, rest) : false;
    let j = i + 1;
    while (!closed && j < lines.length) { closed = take(j, lines[j]); j++; }
    // Blank rows at both ends are no rows (the parser strips them).
    while (found.rows.length && found.rows[found.rows.length - 1] === "") { for (const a of [found.rows, found.lines, found.tails]) a.pop(); }
    while (found.rows.length && found.rows[0] === "") { for (const a of [found.rows, found.lines, found.tails]) a.shift(); }
    i = j - 1;
    if (grid) out.push({ ...found, name: grid[3], kind: KIND[grid[1]] });
    else practiceLayout = found;
  }
  if (practiceLayout) {
    const kind = out.length ? out[0].kind : "maze";
    out.push({ ...practiceLayout, name: practiceName || "practice", kind });
  }
  return out;
}

// The characters a grid of each kind allows (solver/grid.py _LEGEND), with their names.
export const PALETTE = {
  maze: [["#", "wall"], [".", "floor"], ["~", "slippery"], ["G", "goal"], ["S", "start"]],
  oriented: [["#", "wall"], [".", "floor"], ["~", "slippery"], ["G", "goal"], ["S", "start"]],
  firefighter: [["#", "wall"], [".", "floor"], ["~", "slippery"], ["F", "fire"], ["W", "water"], ["S", "start"]],
};

// The rows after painting `ch` at column x of row i (top row first); a new start replaces the old
// one (a grid has one start). Returns the indices of the rows that changed.
export function paint(rows, i, x, ch) {
  if (i < 0 || i >= rows.length || x < 0 || x >= rows[i].length || rows[i][x] === ch) return [];
  const changed = new Set([i]);
  if (ch === "S") {
    rows.forEach((row, k) => {
      if (row.includes("S")) { rows[k] = row.replaceAll("S", "."); changed.add(k); }
    });
  }
  rows[i] = rows[i].slice(0, x) + ch + rows[i].slice(x + 1);
  return [...changed];
}

// Paper cell names: column letters, then the row counted from the bottom (row 0 = bottom).
export function columnLetters(x) {
  let n = x + 1;
  let out = "";
  while (n) {
    const r = (n - 1) % 26;
    out = String.fromCharCode(65 + r) + out;
    n = Math.floor((n - 1) / 26);
  }
  return out;
}

export function cellName(x, i, height) {
  return `${columnLetters(x)}${height - 1 - i}`;
}

export function parseCell(name) {
  const m = /^([A-Z]+)(\d+)$/.exec(name || "");
  if (!m) return null;
  let col = 0;
  for (const ch of m[1]) col = col * 26 + (ch.charCodeAt(0) - 64);
  return { x: col - 1, y: Number(m[2]) };
}
