// The dashboard's live parts: every 5 s the server renders them again (/admin/live) and only the
// parts and rows that changed are swapped in; while text is selected in a changing part, that
// part waits (copying a session id is never interrupted).
import { every, refreshParts } from "./common.js";

const POLL_MS = 5000;
const live = document.getElementById("live");
const note = document.querySelector("[data-testid=live-note]");

if (live) {
  every(POLL_MS, async () => {
    const { paused } = await refreshParts(live.dataset.liveSrc, live);
    if (note) note.hidden = !paused;
  });
}
