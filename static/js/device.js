// The device check before consent (docs/study.md "Entry"): a keyboard (no touch-only device), a
// window at least the configured size, and every browser feature the task uses. Reads the
// browser only; main.js draws the result.

// What the task needs of the browser, each as a check that cannot throw.
const FEATURES = [
  ["fetch", () => typeof window.fetch === "function" && typeof AbortController === "function"],
  ["performance.now", () => typeof performance === "object" && typeof performance.now === "function" && performance.timeOrigin > 0],
  ["requestAnimationFrame", () => typeof window.requestAnimationFrame === "function"],
  ["crypto", () => typeof crypto === "object" && (typeof crypto.randomUUID === "function" || typeof crypto.getRandomValues === "function")],
  ["localStorage", () => {
    try {
      const key = "pl_probe";
      window.localStorage.setItem(key, "1");
      window.localStorage.removeItem(key);
      return true;
    } catch {
      return false;
    }
  }],
  ["Promise", () => typeof Promise === "function" && typeof Promise.prototype.finally === "function"],
];

// A device whose every pointer is coarse (a finger) and that has no fine pointer: a phone or a
// tablet, where the arrow keys the task asks for do not exist.
export function touchOnly() {
  const media = (query) => typeof window.matchMedia === "function" && window.matchMedia(query).matches;
  const coarseOnly = media("(pointer: coarse)") && !media("(any-pointer: fine)");
  const touchNoMouse = (navigator.maxTouchPoints || 0) > 0 && !media("(any-pointer: fine)") && !media("(any-hover: hover)");
  return coarseOnly || touchNoMouse;
}

// [{kind, text}] of what is missing now; empty when the task can start.
export function deviceProblems({ min_width: minWidth, min_height: minHeight }) {
  const problems = [];
  const missing = FEATURES.filter(([, ok]) => !ok()).map(([name]) => name);
  if (missing.length) {
    problems.push({ kind: "browser", text: `Your browser lacks what this study uses (${missing.join(", ")}). Please open the link in a current Chrome, Firefox, Edge or Safari.` });
  }
  if (touchOnly()) {
    problems.push({ kind: "touch", text: "This study is answered with the arrow keys of a keyboard. Please come back on a computer (the same link works there)." });
  }
  const width = window.innerWidth;
  const height = window.innerHeight;
  if (width < minWidth || height < minHeight) {
    problems.push({ kind: "window", text: `Please enlarge the window to at least ${minWidth} × ${minHeight} pixels (it is ${width} × ${height} now), or zoom out with Ctrl and −.` });
  }
  return problems;
}

// Resolves once nothing is missing; onProblems(problems) is called whenever what is missing
// changes (the window's size, live). A missing feature or a touch-only device never resolves.
export function passDeviceCheck(device, onProblems) {
  return new Promise((resolve) => {
    let shown = null;
    const check = () => {
      const problems = deviceProblems(device);
      if (problems.length === 0) {
        window.removeEventListener("resize", check);
        resolve();
        return;
      }
      const key = JSON.stringify(problems);
      if (key !== shown) {
        shown = key;
        onProblems(problems);
      }
    };
    window.addEventListener("resize", check);
    check();
  });
}
