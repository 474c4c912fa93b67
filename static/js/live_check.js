// The pre-recording check: per module present / still / gravity / field as green, amber or
// red, the server's problems in words, and the "Calibrate M3" offer for each module whose
// calibration is missing or stale (the guided capture itself is calibration.js).
import { h } from "./dom.js";
import { SEGMENTS, MODULE_OF, label, sideOf } from "./conventions.js";

const G = 9.81;

function level(cls, text, tip) { return h("td", { class: `lvl lvl-${cls}`, title: tip || "" }, text); }

function presentCell(m) {
  const p = Number(m.present);
  const text = `${Math.round(100 * p)} %`;
  // a clipping gyro is a range problem, not a lost frame: said in the tip (and on the link bar)
  const clipped = Number(m.gyro_clipped) > 0
    ? `; the gyro clipped at its range in ${Math.round(100 * Number(m.gyro_clipped))} % of them` : "";
  return level(p >= 0.95 ? "ok" : p >= 0.5 ? "warn" : "bad", text, `share of frames received${clipped}`);
}
function stillCell(m) { return m.still ? level("ok", "still") : level("warn", "moving", "stand still for the check"); }
function gravityCell(m) {
  const g = m.gravity_m_s2;
  if (!Number.isFinite(g)) return level("bad", "—");
  const err = Math.abs(g - G);
  // gravity is only judged while still: a moving leg's acceleration is not a fault
  if (!m.still) return level("warn", `${g.toFixed(2)}`, "moving: gravity not judged");
  return level(err <= 0.3 ? "ok" : err <= 1.0 ? "warn" : "bad", g.toFixed(2),
    "accelerometer norm at rest, m/s² (expect 9.81)");
}
function fieldCell(m) {
  const fc = m.field_check;
  const warnings = fieldWarnings(fc);
  const b = m.field_norm_uT;
  const text = Number.isFinite(b) ? `${b.toFixed(1)}` : "—";
  if (warnings.length) return level("bad", `${text} ⚠`, warnings.join("; "));
  if (!Number.isFinite(b)) return level("bad", text);
  return level(b >= 20 && b <= 70 ? "ok" : b >= 10 && b <= 100 ? "warn" : "bad", text,
    "magnetic field norm, µT (Earth: about 25–65)");
}

export function fieldWarnings(fc) {
  if (!fc || typeof fc !== "object") return [];
  if (Array.isArray(fc.warnings)) return fc.warnings.map(String);
  if (fc.ok === false) return [fc.message || fc.reason || "field check failed"];
  return [];
}

// "M1 (pelvis) is moving: stand still" × 7 would push everything else out of the card: the
// same sentence for several modules becomes one line naming them (the table has the detail)
const MOVING = /^(M\d) \([^)]*\) is moving: stand still$/;
function groupProblems(problems) {
  const moving = problems.map((p) => MOVING.exec(p)).filter(Boolean).map((m) => m[1]);
  if (moving.length < 2) return problems;
  const rest = problems.filter((p) => !MOVING.test(p));
  return [`${moving.join(", ")} ${moving.length === 7 ? "(all modules) " : ""}are moving: stand still`, ...rest];
}

/** "missing" | "stale" | "ok" for one module: the check's own word when it gives one (it also
 *  knows when today's field disagrees with the record), else the session's calibrated list. */
export function calibrationState(m, code, calibrated) {
  if (m && typeof m.calibration === "string") return m.calibration;
  if (!Array.isArray(calibrated)) return null;
  return calibrated.includes(code) ? "ok" : "missing";
}

/** Modules that need a figure-eight: [{code, seg, state, warn}]. */
export function modulesToCalibrate(check, calibrated) {
  const mods = (check && check.modules) || {};
  const out = [];
  for (const seg of SEGMENTS) {
    const m = mods[seg];
    const code = (m && m.module) || MODULE_OF[seg];
    const state = calibrationState(m, code, calibrated);
    const warn = fieldWarnings(m && m.field_check);
    if (state === "missing" || state === "stale") out.push({ code, seg, state, warn });
  }
  return out;
}

function calCell(state, source) {
  if (state === "ok" && source === "emulator") {
    return level("ok", "ok", "the emulated suit's own figure-eight calibration, consistent with today's field");
  }
  if (state === "ok") return level("ok", "ok", "calibration stored and consistent with today's field");
  if (state === "stale") return level("warn", "stale", "old, or today's field disagrees with it: repeat the figure-eight");
  if (state === "missing") return level("bad", "missing", "no calibration stored: do the figure-eight");
  return level("", "…", "calibration not known yet");
}

/** Render into `box` from a /api/live/check answer and the session's calibrated modules.
 *  Rebuilt every second, so it holds nothing interactive (a click on a node that is
 *  replaced mid-press is lost); the calibrate buttons live in calibrationOffer. */
export function renderCheck(box, check, calibrated) {
  const mods = check.modules || {};
  const rows = SEGMENTS.map((seg) => {
    const m = mods[seg] || { module: MODULE_OF[seg], present: 0 };
    const code = m.module || MODULE_OF[seg];
    return h("tr", { class: `side-${sideOf(seg)}`, "data-module": code },
      h("th", { scope: "row" }, `${code} `, h("span", { class: "muted" }, label(seg))),
      presentCell(m), stillCell(m), gravityCell(m), fieldCell(m),
      calCell(calibrationState(mods[seg], code, calibrated), m.calibration_source));
  });
  box.replaceChildren(
    h("h2", {}, "Pre-recording check ", h("span", { class: `badge ${check.ready ? "state-ready" : "state-failed"}`,
      id: "live-ready" }, check.ready ? "ready to record" : "not ready")),
    h("table", { class: "data-table compact check-table" },
      h("thead", {}, h("tr", {}, [["Module", ""], ["Frames", "share of frames received"], ["Still", ""],
        ["|g|", "accelerometer norm, m/s² (9.81 at rest)"], ["|B|", "magnetic field norm, µT"],
        ["Cal.", "magnetometer calibration: ok, stale or missing"]]
        .map(([c, tip]) => h("th", { scope: "col", title: tip }, c)))), h("tbody", {}, rows)),
    check.problems && check.problems.length
      ? h("ul", { class: "problems", id: "live-problems" }, groupProblems(check.problems).map((p) => h("li", {}, p)))
      : h("p", { class: "ok-text", id: "live-problems" }, "No problems found."),
    // the swap check needs a few steps: standing, it says so instead of judging
    check.swaps && check.swaps.note
      ? h("p", { class: "muted", id: "live-swap-note" }, check.swaps.note)
      : check.swaps && check.swaps.walking && !check.swaps.suspects.length
        ? h("p", { class: "ok-text", id: "live-swap-note" },
          "Walking: no modules look swapped (shanks and feet by side, thighs above shanks).")
        : "");
}

/** The "Calibrate M3" offer: one button per module whose calibration is missing or stale.
 *  `update(need, busy)` rebuilds only when the list or the running capture changes. */
export function calibrationOffer(onCalibrate) {
  const el = h("div", { class: "calibration-guidance", id: "calibration-guidance", hidden: true });
  let key = null;
  function update(need, busy) {
    const k = JSON.stringify([need, busy]);
    if (k === key) return;
    key = k;
    el.hidden = !need.length;
    if (!need.length) { el.replaceChildren(); return; }
    el.replaceChildren(
      h("p", { class: "cal-offer-head" }, h("strong", {}, "Magnetometer calibration"),
        need.length > 1 ? ` needed for ${need.length} modules` : " needed",
        " — a guided figure-eight of about 30 s each, one module at a time."),
      h("ul", { class: "cal-offer", "data-modules": need.map((n) => n.code).join(" ") },
        need.map((n) => h("li", { "data-module": n.code },
          h("button", { class: "button calibrate-module", type: "button", "data-module": n.code,
            disabled: Boolean(busy), title: busy ? `finish or cancel ${busy} first` : "",
            onclick: () => onCalibrate(n.code) }, `Calibrate ${n.code}`),
          h("span", {}, ` ${label(n.seg)} `),
          h("span", { class: `badge ${n.state === "missing" ? "state-failed" : "state-analysing"}` }, n.state),
          n.warn.length ? h("div", { class: "muted small" }, n.warn.join("; ")) : null))));
  }
  return { el, update };
}
