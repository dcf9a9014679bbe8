// The maze trial, as a plugin in jsPsych's spirit: it declares its parameters (with units) and the
// data fields it produces, ends exactly once, and clears every timer and listener it set.

import { drawMaze } from "./render.js";
import { Responder, keysFor } from "./input.js";

export const mazeTrial = {
  name: "maze-prediction",
  parameters: {
    trial: { type: "object", description: "one entry of GET /api/session `trials`" },
    start_step: { type: "int", unit: "step (0-based)", default: 0 },
    robot_color: { type: "string", unit: "CSS color" },
    move_delay_ms: { type: "float", unit: "ms", default: 300, description: "key taken -> robot moves" },
    end_delay_ms: { type: "float", unit: "ms", default: 300, description: "robot at the goal -> end" },
    feedback: { type: "bool", default: false },
    feedback_ms: { type: "float", unit: "ms", default: 250 },
    on_response: { type: "function", description: "called with each prediction as it is made" },
    on_early_press: { type: "function", description: "called with each early press" },
  },
  // One record per prediction, passed to on_response (and returned at the end, in order).
  data: {
    block: "int, 0 = practice",
    maze_position: "int, 0-based position in the block",
    step: "int, 0-based",
    key: "up | down | left | right; oriented robot: forward | turn_left | turn_right",
    rt_ms: "float ms = key_ts - onset_ts",
    onset_ts: "float ms, rAF timestamp of the frame that painted the robot at cells[step]",
    key_ts: "float ms, keydown event.timeStamp",
    time_origin: "float ms since epoch, performance.timeOrigin",
    early_presses: "int, arrow presses before the onset of this step",
  },

  // Resolves with {responses, completed: true} after the last step, or {completed: false} if
  // aborted by the returned controller. Never resolves twice.
  run(root, params) {
    const p = { ...defaults(), ...params };
    const { trial } = p;
    const steps = trial.actions.length;
    const view = drawMaze(root, {
      layout: trial.layout,
      robotColor: p.robot_color,
      phase: trial.phase,
      block: trial.block,
      maze: trial.maze,
      mazePosition: trial.maze_position,
      kind: trial.kind ?? "maze",
    });
    const stateAt = (atStep) => (trial.states ? trial.states[atStep] : null);
    const timers = new Set();
    const responses = [];
    let ended = false;
    let step = p.start_step;
    let resolveEnd;
    const finished = new Promise((resolve) => {
      resolveEnd = resolve;
    });

    const later = (fn, ms) => {
      const id = setTimeout(() => {
        timers.delete(id);
        fn();
      }, ms);
      timers.add(id);
    };

    const end = (result) => {
      if (ended) return;
      ended = true;
      for (const id of timers) clearTimeout(id);
      timers.clear();
      responder.detach();
      view.setAwaiting(false);
      resolveEnd({ ...result, responses });
    };

    const present = (atStep) => {
      responder.presentNextFrame(
        () => view.showRobot(trial.cells[atStep], atStep, stateAt(atStep)),
        () => view.setAwaiting(true),
      );
    };

    const responder = new Responder({
      keys: keysFor(trial.kind),
      onResponse(response) {
        view.setAwaiting(false);
        const record = {
          block: trial.block,
          maze_position: trial.maze_position,
          step,
          key: response.key,
          rt_ms: response.rt_ms,
          onset_ts: response.onset_ts,
          key_ts: response.key_ts,
          time_origin: performance.timeOrigin,
          early_presses: response.early_presses,
        };
        responses.push(record);
        p.on_response(record);
        if (p.feedback) {
          view.setFeedback(response.key === trial.actions[step] ? "correct" : "wrong");
          later(() => view.setFeedback(null), p.feedback_ms);
        }
        step += 1;
        if (step < steps) {
          later(() => present(step), p.move_delay_ms);
        } else {
          // The robot reaches its last cell (the goal); nothing is asked there.
          later(() => {
            responder.drawNextFrame(() => {
              view.showRobot(trial.cells[steps], steps, stateAt(steps));
              view.markDone();
            });
            later(() => end({ completed: true }), p.end_delay_ms);
          }, p.move_delay_ms);
        }
      },
      onEarly(press) {
        p.on_early_press({
          block: trial.block,
          maze_position: trial.maze_position,
          step,
          key: press.key,
          key_ts: press.key_ts,
        });
      },
    });

    // First position: drawn at once (not timed), then the onset frame for start_step.
    view.showRobot(trial.cells[step], step, stateAt(step));
    responder.attach();
    if (step >= steps) {
      later(() => end({ completed: true }), 0);
    } else {
      present(step);
    }
    return { finished, abort: () => end({ completed: false }) };
  },
};

function defaults() {
  const out = {};
  for (const [name, spec] of Object.entries(mazeTrial.parameters)) {
    if ("default" in spec) out[name] = spec.default;
  }
  out.on_response = () => {};
  out.on_early_press = () => {};
  return out;
}
