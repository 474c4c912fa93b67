// The pre-recording check: per module present / still / gravity / field as green, amber or
// red, the server's problems in words, and what to do about a missing calibration.
import { h } from "./dom.js";
import { SEGMENTS, MODULE_OF, label, sideOf } from "./conventions.js";

const G = 9.81;

function level(cls, text, tip) { return h("td", { class: `lvl lvl-${cls}`, title: tip || "" }, text); }

function presentCell(m) {
  const p = Number(m.present);
  const text = `${Math.round(100 * p)} %`;
  return level(p >= 0.95 ? "ok" : p >= 0.5 ? "warn" : "bad", text, "share of frames received");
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

/** Render into `box` from a /api/live/check answer and the session's calibrated modules. */
export function renderCheck(box, check, calibrated) {
  const mods = check.modules || {};
  const rows = SEGMENTS.map((seg) => {
    const m = mods[seg] || { module: MODULE_OF[seg], present: 0 };
    return h("tr", { class: `side-${sideOf(seg)}`, "data-module": m.module || MODULE_OF[seg] },
      h("th", { scope: "row" }, `${m.module || MODULE_OF[seg]} `, h("span", { class: "muted" }, label(seg))),
      presentCell(m), stillCell(m), gravityCell(m), fieldCell(m), calCell(m.module || MODULE_OF[seg]));
  });
  function calCell(code) {
    if (!Array.isArray(calibrated)) return level("", "…", "calibration not known yet");
    return calibrated.includes(code) ? level("ok", "✓", "calibrated")
      : level("warn", "⚠", "calibration missing or stale — do a figure-eight with this module");
  }
  // one line for all modules that need it: seven identical sentences would bury the rest
  const need = [];
  for (const seg of SEGMENTS) {
    const code = (mods[seg] && mods[seg].module) || MODULE_OF[seg];
    const warn = fieldWarnings(mods[seg] && mods[seg].field_check);
    const missing = Array.isArray(calibrated) && !calibrated.includes(code);
    if (missing || warn.length) need.push({ code, seg, warn });
  }
  const guidance = need.length ? [h("li", { "data-modules": need.map((n) => n.code).join(" ") },
    h("strong", {}, need.map((n) => `${n.code} (${label(n.seg)})`).join(", ")), ": ",
    "calibration missing or stale — do a figure-eight with ",
    need.length > 1 ? "each of these modules." : "this module.",
    need.filter((n) => n.warn.length).map((n) => h("div", { class: "muted small" },
      `${n.code}: ${n.warn.join("; ")}`)))] : [];
  box.replaceChildren(
    h("h2", {}, "Pre-recording check ", h("span", { class: `badge ${check.ready ? "state-ready" : "state-failed"}`,
      id: "live-ready" }, check.ready ? "ready to record" : "not ready")),
    h("table", { class: "data-table compact check-table" },
      h("thead", {}, h("tr", {}, [["Module", ""], ["Frames", "share of frames received"], ["Still", ""],
        ["|g|", "accelerometer norm, m/s² (9.81 at rest)"], ["|B|", "magnetic field norm, µT"],
        ["Cal.", "magnetometer calibration stored"]]
        .map(([c, tip]) => h("th", { scope: "col", title: tip }, c)))), h("tbody", {}, rows)),
    check.problems && check.problems.length
      ? h("ul", { class: "problems", id: "live-problems" }, check.problems.map((p) => h("li", {}, p)))
      : h("p", { class: "ok-text", id: "live-problems" }, "No problems found."),
    guidance.length ? h("div", { class: "calibration-guidance", id: "calibration-guidance" },
      h("ul", {}, guidance),
      h("p", { class: "muted small" }, "How: move the module slowly through a figure-eight "
        + "(all orientations) away from metal for about 30 s. The guided capture is not on this "
        + "page yet: record it with the gaitdash command line, or store a calibration record "
        + "with PUT /api/modules/{code}/calibration.")) : null);
}
