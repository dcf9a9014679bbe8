// The maze trial, as a plugin in jsPsych's spirit: it declares its parameters (with units) and the
// data fields it produces, ends exactly once, and clears every timer and listener it set.

import { drawMaze } from "./render.js";
import { Responder, keysFor } from "./input.js";

export const mazeTrial = {
  name: "maze-prediction",
  parameters: {
    trial: { type: "object", description: "one entry of GET /api/session `trials` (cells[0..k], steps)" },
    start_step: { type: "int", unit: "step (0-based)", default: 0 },
    robot_color: { type: "string", unit: "CSS color" },
    robot_marker: { type: "string", default: "", description: "the robot's shape, drawn in it" },
    floor_color: { type: "string", unit: "CSS color", default: "" },
    goal_color: { type: "string", unit: "CSS color", default: "" },
    move_delay_ms: { type: "float", unit: "ms", default: 300, description: "key taken -> robot moves (at the earliest)" },
    end_delay_ms: { type: "float", unit: "ms", default: 300, description: "robot at the goal -> end" },
    late_after_ms: { type: "float", unit: "ms", default: 1000, description: "key press -> 'waiting' note if the move has not arrived" },
    key_feedback: { type: "bool", default: true, description: "the chosen arrow shown, never right/wrong" },
    key_feedback_ms: { type: "float", unit: "ms", default: 150 },
    feedback: { type: "bool", default: false },
    feedback_ms: { type: "float", unit: "ms", default: 250 },
    on_response: { type: "function", description: "called with each prediction; returns its client_id" },
    reveal: { type: "function", description: "(step, client_id) -> Promise of {robot_action, next_cell[, next_state]}" },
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

  // Resolves with {responses, completed: true} after the last step, {completed: false} if aborted
  // by the returned controller, or {completed: false, refused: true} if the server refused a
  // prediction for good (the caller rebuilds from the server's state). Never resolves twice.
  //
  // The robot's next cell (and, for the firefighter and oriented robots, its next state key)
  // comes from reveal(): with study.reveal = "after_prediction" it is the
  // acknowledgement of the stored prediction, so the move is shown once both the move delay has
  // passed and the acknowledgement has arrived; a late one shows a calm note after late_after_ms.
  run(root, params) {
    const p = { ...defaults(), ...params };
    const { trial } = p;
    const steps = trial.steps ?? trial.actions.length;
    const cells = [...trial.cells];
    const view = drawMaze(root, {
      layout: trial.layout,
      robotColor: p.robot_color,
      robotMarker: p.robot_marker,
      floorColor: p.floor_color,
      goalColor: p.goal_color,
      phase: trial.phase,
      block: trial.block,
      maze: trial.maze,
      mazePosition: trial.maze_position,
      kind: trial.kind ?? "maze",
    });
    // The state keys beside the cells (tank, heading), cut like the cells; null for mazes.
    const states = trial.states ? [...trial.states] : null;
    const stateAt = (atStep) => (states ? states[atStep] ?? null : null);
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
      return id;
    };
    const cancel = (id) => {
      clearTimeout(id);
      timers.delete(id);
    };
    const sleep = (ms) => new Promise((resolve) => later(resolve, ms));

    const end = (result) => {
      if (ended) return;
      ended = true;
      for (const id of timers) clearTimeout(id);
      timers.clear();
      responder.detach();
      view.setAwaiting(false);
      view.setLate(false);
      resolveEnd({ ...result, responses });
    };

    // The cell after `atStep` (from the acknowledgement), with the late note while it is awaited.
    const moveOf = (atStep, clientId) => {
      const lateTimer = later(() => view.setLate(true), p.late_after_ms);
      return p.reveal(atStep, clientId).then(
        (move) => {
          cancel(lateTimer);
          if (cells.length <= atStep + 1) cells[atStep + 1] = move.next_cell;
          if (states && states.length <= atStep + 1) states[atStep + 1] = move.next_state;
          return move;
        },
        (error) => {
          cancel(lateTimer);
          throw error;
        },
      );
    };

    const present = (atStep) => {
      view.setLate(false);
      responder.presentNextFrame(
        () => view.showRobot(cells[atStep], atStep, stateAt(atStep)),
        () => view.setAwaiting(true),
      );
    };

    const advance = (answered, clientId) => {
      Promise.all([moveOf(answered, clientId), sleep(p.move_delay_ms)]).then(
        ([move]) => {
          if (ended) return;
          if (p.feedback) {
            view.setFeedback(responses[responses.length - 1].key === move.robot_action ? "correct" : "wrong");
            later(() => view.setFeedback(null), p.feedback_ms);
          }
          if (answered + 1 < steps) {
            present(answered + 1);
          } else {
            // The robot reaches its last cell (the goal); nothing is asked there.
            view.setLate(false);
            responder.drawNextFrame(() => {
              view.showRobot(cells[steps], steps, stateAt(steps));
              view.markDone();
            });
            later(() => end({ completed: true }), p.end_delay_ms);
          }
        },
        () => end({ completed: false, refused: true }),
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
        const clientId = p.on_response(record);
        if (p.key_feedback) {
          // Neutral: the arrow chosen, never whether it was the robot's move.
          view.showKey(response.key);
          later(() => view.showKey(null), p.key_feedback_ms);
        }
        const answered = step;
        step += 1;
        advance(answered, clientId);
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

    responder.attach();
    if (step >= steps) {
      const last = Math.min(steps, cells.length - 1);
      view.showRobot(cells[last], steps, stateAt(last));
      later(() => end({ completed: true }), 0);
    } else if (cells[step] !== undefined) {
      // First position: drawn at once (not timed), then the onset frame for start_step.
      view.showRobot(cells[step], step, stateAt(step));
      present(step);
    } else {
      // Resumed after a reload with the previous step still in the outbox: its acknowledgement
      // brings the cell to ask from.
      view.showRobot(cells[cells.length - 1], cells.length - 1, stateAt(cells.length - 1));
      moveOf(step - 1, null).then(
        () => {
          if (!ended) present(step);
        },
        () => end({ completed: false, refused: true }),
      );
    }
    return { finished, abort: () => end({ completed: false }) };
  },
};

function defaults() {
  const out = {};
  for (const [name, spec] of Object.entries(mazeTrial.parameters)) {
    if ("default" in spec) out[name] = spec.default;
  }
  out.on_response = () => null;
  out.on_early_press = () => {};
  out.reveal = () => Promise.reject(new Error("mazeTrial: no reveal() given"));
  return out;
}
