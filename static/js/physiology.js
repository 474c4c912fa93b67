// No impossible angle on screen: each joint angle against its physiological range (the
// limits come with the session detail, `physiological_range_deg`, from fusion/physiology.py).
// A sample outside is a measurement failure, not a patient: it is cut out of the line (a gap)
// and marked with a red × at the range's edge, the readout flags it, the header counts it, and
// no plot's axis is stretched by it.
import { h } from "./dom.js";
import { label, COLUMN_LABEL } from "./conventions.js";

export const OUTSIDE_COLOUR = "#e53e3e";
const Y_PAD_MIN_DEG = 4;  // the axis keeps this much room around what is drawn

/** "−15…150°": a range as the page writes it (a real minus sign). */
export function rangeText([lo, hi]) {
  const n = (x) => `${x < 0 ? "−" : ""}${Math.abs(x).toFixed(0)}`;
  return `${n(lo)}…${n(hi)}°`;
}

export function outsideWords(lim) {
  return `outside the physiological range (${rangeText(lim)}): not a measurement to trust`;
}

/** [low, high] of one joint's angle ("left_knee", "flexion"), null when unknown. */
export function limitOf(ranges, joint, column) {
  const kind = joint.split("_").pop();
  const lim = ranges && ranges[kind] && ranges[kind][column];
  return Array.isArray(lim) && lim.length === 2 ? lim : null;
}

export function isOutside(lim, v) {
  return lim !== null && typeof v === "number" && (v < lim[0] || v > lim[1]);
}

/** One column split: the line's y with the outside samples as gaps (null), and the outside
 *  samples themselves (time, value, the edge they are drawn at). */
export function splitOutside(time, values, lim) {
  const y = values.slice();
  const out = { x: [], edge: [], value: [] };
  if (!lim) return { y, out };
  for (let i = 0; i < y.length; i += 1) {
    const v = y[i];
    if (!isOutside(lim, v)) continue;
    y[i] = null;
    out.x.push(time[i]);
    out.value.push(v);
    out.edge.push(v < lim[0] ? lim[0] : lim[1]);
  }
  return { y, out };
}

/** The × markers of one column's outside samples (no trace when there are none). */
export function outsideTrace(out, lim, name) {
  if (!out.x.length) return null;
  return { type: "scatter", mode: "markers", x: out.x, y: out.edge, customdata: out.value,
    name: `${name}: outside the physiological range`, meta: { outside: true, range: lim },
    marker: { symbol: "x", size: 7, color: OUTSIDE_COLOUR, line: { width: 1.5, color: OUTSIDE_COLOUR } },
    hovertemplate: `%{customdata:.0f}° — ${outsideWords(lim)}<extra>${name}</extra>` };
}

/** A y range around what the traces draw (lines and markers): every drawn value is within
 *  its range, so no impossible value can stretch the axis. null when nothing is drawn. */
export function drawnYRange(traces) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const tr of traces) {
    for (const v of tr.y || []) {
      if (typeof v !== "number" || !Number.isFinite(v)) continue;
      if (v < lo) lo = v;
      if (v > hi) hi = v;
    }
  }
  if (!(hi >= lo)) return null;
  const pad = Math.max(Y_PAD_MIN_DEG, 0.06 * (hi - lo));
  return [lo - pad, hi + pad];
}

// which joint-angle lines the page draws, by the analysis' method names; the flexion of the
// hinge-heading knees is the 9-axis one (not drawn twice), so it is not counted either
const METHOD_WORDS = { joint_angles: "", constraint_knee_flexion: " (no magnetometer)",
  constraint_knee_angles: " (heading from the hinge)" };
const DRAWN = (method, angle) => !(method === "constraint_knee_angles" && angle === "flexion");

const share = (x) => (x < 0.001 ? "< 0.1 %" : x < 0.01 ? `${(100 * x).toFixed(1)} %`
  : `${Math.round(100 * x)} %`);

/** The joint angles that left their range, as [{text, tip}] ("Left knee flexion outside its
 *  range 3 % of the time"); [] when none did, null when there is nothing to judge. */
export function outsideItems(rangeFlags) {
  // none stored (an older analysis) or nothing to judge (no joint angles were computed)
  if (!rangeFlags || !Object.values(rangeFlags).some((j) => j && Object.keys(j).length)) return null;
  const items = [];
  for (const [method, joints] of Object.entries(rangeFlags)) {
    for (const [joint, angles] of Object.entries(joints || {})) {
      for (const [angle, f] of Object.entries(angles || {})) {
        if (!f || !(f.outside_share > 0) || !DRAWN(method, angle)) continue;
        const what = `${label(joint)} ${COLUMN_LABEL[angle] || angle}${METHOD_WORDS[method] ?? ` (${method})`}`;
        items.push({ share: f.outside_share,
          text: `${what} outside its range ${share(f.outside_share)} of the time`,
          tip: `${what}: ${share(f.outside_share)} of the samples outside ${rangeText([f.low_deg,
            f.high_deg])}${typeof f.worst_deg === "number" ? `, worst ${f.worst_deg.toFixed(0)}°` : ""}` });
      }
    }
  }
  return items.sort((a, b) => b.share - a.share);
}

/** The header's flag: which joint angles left their range and for how long (one flag; the
 *  full list in its tooltip); "within" when none did; null for an analysis stored before
 *  the flags or one without joint angles. */
export function rangeSummary(rangeFlags) {
  const items = outsideItems(rangeFlags);
  if (items === null) return null;
  const why = "Limits: the active range of motion of healthy adults (AAOS; Norkin & White) "
    + "widened by about 10° for calibration and skin-mounted sensors. A value outside is a "
    + "measurement failure, not a patient: it is not drawn as a line but marked × at the "
    + "range's edge, and flagged ⚠ beside the number.";
  if (!items.length) {
    return h("span", { class: "flag ok", id: "range-summary", title: why },
      "✓ joint angles: within their physiological ranges");
  }
  const shown = items.slice(0, 3).map((x) => x.text).join("; ");
  const more = items.length > 3 ? `; +${items.length - 3} more` : "";
  return h("span", { class: "flag bad", id: "range-summary",
    title: `${items.map((x) => x.tip).join("\n")}\n${why}` }, `⚠ ${shown}${more}`);
}
