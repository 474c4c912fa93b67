// The live workflow in its order, always in sight: connect → pre-recording check →
// calibration where needed → record → stop. Each step says where it stands in words, so a new
// user sees what comes next (and why Record waits for the check).
import { h } from "./dom.js";

const STEPS = [
  ["connect", "Connect"], ["check", "Check"], ["calibrate", "Calibrate"],
  ["record", "Record"], ["stop", "Stop"],
];

/** `update(state)`: {connected, port, check (the last /api/live/check or null), need (modules
 *  to calibrate), recording, saved (the last recorded session id)}. */
export function liveSteps() {
  const items = {};
  const el = h("ol", { class: "live-steps", id: "live-steps", "aria-label": "Live workflow" },
    STEPS.map(([key, name]) => {
      const note = h("span", { class: "step-note" });
      items[key] = { li: h("li", { "data-step": key, "data-state": "todo" },
        h("strong", {}, name), " ", note), note };
      return items[key].li;
    }));

  function set(key, state, text) {
    items[key].li.dataset.state = state;
    items[key].note.textContent = text;
  }

  function update({ connected, check, need = [], recording, saved }) {
    const ready = Boolean(check && check.ready);
    set("connect", connected ? "done" : "current", connected ? "connected" : "switch the suit on, then Connect");
    if (!connected) set("check", "todo", "after connecting");
    else if (recording) set("check", "done", "done before recording");
    else if (!check) set("check", "current", "checking…");
    else if (ready) set("check", "done", "passed: ready to record");
    else {
      const n = (check.problems || []).length;
      set("check", "current", n ? `${n} problem${n > 1 ? "s" : ""}: see below` : "not ready yet");
    }
    if (!connected) set("calibrate", "todo", "where needed");
    else if (need.length) {
      set("calibrate", recording ? "todo" : "current",
        `${need.map((n) => n.code).join(", ")}: figure-eight recommended`);
    } else set("calibrate", check || recording ? "done" : "todo", check || recording ? "all modules calibrated" : "where needed");
    if (recording) set("record", "current", "recording");
    else if (connected && ready) set("record", "current", "press ● Record");
    else set("record", "todo", saved ? "recorded" : "after the check");
    if (recording) set("stop", "current", "■ Stop when the trial is done");
    else set("stop", saved ? "done" : "todo", saved ? "saved: the session is analysed" : "");
  }
  return { el, update };
}
