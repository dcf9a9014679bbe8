// Keys and timing (lab.js / jsPsych KeyboardListenerAPI habits, docs/timing.md):
// - onset = the requestAnimationFrame timestamp of the frame whose callback made the change, so the
//   change is painted in that frame;
// - key time = the first keydown's event.timeStamp (same clock: performance.now() origin);
// - event.repeat and keys outside the trial's map are ignored (ArrowDown for the oriented robot);
//   arrow keydowns never scroll the page;
// - a press before the onset (not awaiting, or event.timeStamp < onset) is an early press, not
//   the prediction.

export const ARROW_KEYS = {
  ArrowUp: "up",
  ArrowDown: "down",
  ArrowLeft: "left",
  ArrowRight: "right",
};

// The oriented robot (docs/api.md): three keys, sent as its action names. ArrowDown is no answer.
export const ORIENTED_KEYS = {
  ArrowUp: "forward",
  ArrowLeft: "turn_left",
  ArrowRight: "turn_right",
};

// The key map of a trial's grid kind (GET /api/session `kind`).
export function keysFor(kind) {
  return kind === "oriented" ? ORIENTED_KEYS : ARROW_KEYS;
}

const SCROLL_KEYS = new Set([" ", "PageUp", "PageDown", "Home", "End", ...Object.keys(ARROW_KEYS)]);

export class Responder {
  // onResponse({key, onset_ts, key_ts, rt_ms, early_presses}); onEarly({key, key_ts}).
  // keys: event.key -> the answer it stands for (ARROW_KEYS, or ORIENTED_KEYS).
  constructor({ target = window, onResponse, onEarly = () => {}, keys = ARROW_KEYS }) {
    this.keys = keys;
    this.target = target;
    this.onResponse = onResponse;
    this.onEarly = onEarly;
    this.awaiting = false;
    this.onsetTs = null;
    this.earlyPresses = 0;
    this.frameId = null;
    this.attached = false;
    this.handleKeydown = this.handleKeydown.bind(this);
  }

  attach() {
    if (this.attached) return;
    // Capture phase on window: we see the key before anything on the page can stop it.
    this.target.addEventListener("keydown", this.handleKeydown, { capture: true });
    this.attached = true;
  }

  // Schedules draw() for the next frame; in that frame's callback the change is made and its
  // timestamp becomes the onset. afterOnset(onsetTs) runs in the same callback (sets data-awaiting).
  presentNextFrame(draw, afterOnset = () => {}) {
    this.cancelFrame();
    this.awaiting = false;
    this.frameId = requestAnimationFrame((frameTs) => {
      this.frameId = null;
      draw();
      this.onsetTs = frameTs;
      this.awaiting = true;
      afterOnset(frameTs);
    });
  }

  // An untimed change in the next frame (e.g. the robot reaching the goal): nothing is awaited.
  drawNextFrame(draw) {
    this.cancelFrame();
    this.awaiting = false;
    this.frameId = requestAnimationFrame(() => {
      this.frameId = null;
      draw();
    });
  }

  cancelFrame() {
    if (this.frameId !== null) {
      cancelAnimationFrame(this.frameId);
      this.frameId = null;
    }
  }

  handleKeydown(event) {
    const key = this.keys[event.key];
    if (!key) {
      // Not a response, but the maze must not scroll away under the participant's eyes either.
      if (SCROLL_KEYS.has(event.key)) event.preventDefault();
      return;
    }
    event.preventDefault();
    if (event.repeat) return;
    const keyTs = event.timeStamp;
    if (!this.awaiting || this.onsetTs === null || keyTs < this.onsetTs) {
      this.earlyPresses += 1;
      this.onEarly({ key, key_ts: keyTs });
      return;
    }
    this.awaiting = false;
    const response = {
      key,
      onset_ts: this.onsetTs,
      key_ts: keyTs,
      rt_ms: keyTs - this.onsetTs,
      early_presses: this.earlyPresses,
    };
    this.earlyPresses = 0;
    this.onsetTs = null;
    this.onResponse(response);
  }

  detach() {
    this.cancelFrame();
    this.awaiting = false;
    if (this.attached) {
      this.target.removeEventListener("keydown", this.handleKeydown, { capture: true });
      this.attached = false;
    }
  }
}

// Enter (or a click on the button) continues; resolves once. Returns a cancel function too.
export function waitForContinue(button, { target = window } = {}) {
  let done = false;
  let resolvePromise;
  const promise = new Promise((resolve) => {
    resolvePromise = resolve;
  });
  const finish = () => {
    if (done) return;
    done = true;
    target.removeEventListener("keydown", onKey, { capture: true });
    button.removeEventListener("click", finish);
    resolvePromise();
  };
  const onKey = (event) => {
    if (event.key !== "Enter" || event.repeat) return;
    event.preventDefault();
    finish();
  };
  target.addEventListener("keydown", onKey, { capture: true });
  button.addEventListener("click", finish);
  return promise;
}
