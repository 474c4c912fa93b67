// Quality flags in words, placed beside the numbers they qualify (a ⚠ with a tooltip).
import { h } from "./dom.js";
import { SEGMENTS, label } from "./conventions.js";

const pct = (x) => `${(100 * x).toFixed(1)} %`;
const secs = (x) => (x >= 100 ? `${x.toFixed(0)} s` : `${Number(x.toPrecision(2))} s`);
//: fusion.hinge_heading.DEVIATION_FLAG_DEG: a shank whose 9-axis heading relative to the thigh
//: strays further than this from the knee hinge's is flagged (undisturbed walk: ≤ 1.4°)
const HINGE_FLAG_DEG = 5;
const hingeOff = (q) => typeof q.hinge_heading_deviation_deg === "number"
  && q.hinge_heading_deviation_deg > HINGE_FLAG_DEG;

// the joint between two leg segments, or the other leg's same segment (fusion/body_headings.py)
function linkName(a, b) {
  const [sa, pa] = a.split("_");
  const [sb, pb] = b.split("_");
  if (sa !== sb) return "other leg";
  const parts = new Set([pa, pb]);
  if (parts.has("thigh") && parts.has("shank")) return "knee";
  if (parts.has("shank") && parts.has("foot")) return "ankle";
  return `${label(b).toLowerCase()}`;
}

/** The body contradicted this module's magnetometer heading (`QualityFlags.heading_check`):
 *  "magnetometer heading contradicts the body by 174° (knee) — joints use the constraint
 *  heading from the left thigh"; null when it was not replaced. */
export function headingContradiction(q) {
  const hc = q && q.heading_check;
  if (!hc || !hc.replaced) return null;
  const dev = hc.deviation_deg || {};
  // by how much: to the neighbour whose heading it now takes, else the worst disagreement
  let by = hc.reference;
  if (!by || typeof dev[by] !== "number") {
    by = Object.keys(dev).filter((k) => Number.isFinite(dev[k]))
      .sort((a, b) => Math.abs(dev[b]) - Math.abs(dev[a]))[0];
  }
  const deg = by !== undefined ? `by ${Math.abs(dev[by]).toFixed(0)}° (${linkName(hc.segment, by)}) ` : "";
  return `magnetometer heading contradicts the body ${deg}— ${hc.reference
    ? `joints use the constraint heading from the ${label(hc.reference).toLowerCase()}`
    : "no neighbouring module to take a heading from: its joints' rotation is not to trust"}`;
}

/** Problems of one segment's module as sentences; [] when clean. */
export function segmentIssues(q) {
  if (!q) return [];
  const out = [];
  if (q.dropped_frames) out.push(`${q.dropped_frames} dropped frames`);
  if (q.gyro_invalid_share) out.push(`gyroscope invalid ${pct(q.gyro_invalid_share)}`);
  if (q.accel_invalid_share) out.push(`accelerometer invalid ${pct(q.accel_invalid_share)}`);
  if (q.mag_stale_or_invalid_share) {
    out.push(`magnetometer stale/invalid ${pct(q.mag_stale_or_invalid_share)}`);
  }
  if (q.gyro_bridged_samples) out.push(`${q.gyro_bridged_samples} gyroscope samples bridged`);
  if (q.gaps) {
    out.push(`${q.gaps} gap(s) in time, ${secs(q.gap_missing_s)} without data (longest `
      + `${secs(q.longest_gap_s)}; re-initialised after ${q.gaps_reinitialised || 0})`);
  }
  if (q.still_period_found === false) out.push("no still period found (gyro offset not estimated)");
  if (q.magnetic_disturbance_share > 0.01) {
    out.push(`magnetic field disturbed ${pct(q.magnetic_disturbance_share)} of the time `
      + "(steel or a magnet nearby: the heading was held by the gyroscope meanwhile)");
  }
  if (hingeOff(q)) {
    out.push(`heading off the knee hinge's by up to ${q.hinge_heading_deviation_deg.toFixed(1)}° `
      + "(a field turned at the thigh or shank: the green knee angles do not use it)");
  }
  if (q.alignment_note) out.push(q.alignment_note);
  // first: it decides which of this module's angles are the magnetometer's
  const contradicted = headingContradiction(q);
  if (contradicted) out.unshift(contradicted);
  return out;
}

export function warnMark(issues, who = "") {
  if (!issues.length) return null;
  const text = `${who ? `${who}: ` : ""}${issues.join("; ")}`;
  return h("span", { class: "warn", title: text, "aria-label": text, role: "img" }, "⚠");
}

/** The header's one-line summary over all seven modules. */
export function qualitySummary(quality) {
  if (!quality) return [h("span", { class: "muted" }, "no quality flags (analysis pending)")];
  const segs = SEGMENTS.filter((s) => quality[s]);
  const dropped = segs.reduce((n, s) => n + (quality[s].dropped_frames || 0), 0);
  const invalid = segs.filter((s) => ["gyro_invalid_share", "accel_invalid_share",
    "mag_stale_or_invalid_share"].some((k) => quality[s][k] > 0));
  const still = segs.filter((s) => quality[s].still_period_found);
  const flag = (ok, text, tip) => h("span", { class: ok ? "flag ok" : "flag bad", title: tip || text },
    ok ? "✓ " : "⚠ ", text);
  const judged = segs.filter((s) => typeof quality[s].magnetic_disturbance_share === "number");
  const disturbed = judged.filter((s) => quality[s].magnetic_disturbance_share > 0.01);
  const magnetic = judged.length ? [flag(disturbed.length === 0, disturbed.length
    ? `magnetic disturbance: ${disturbed.map((s) => `${label(s)} ${pct(quality[s]
      .magnetic_disturbance_share)}`).join(", ")}` : "magnetic field: undisturbed",
  disturbed.length ? "the field's strength or dip left its reference there: the heading "
    + "(and so joint rotation angles) rests on the gyroscope for that time"
    : "field strength and dip stayed at their reference on every module")] : [];
  const shanks = segs.filter((s) => typeof quality[s].hinge_heading_deviation_deg === "number");
  const turned = shanks.filter((s) => hingeOff(quality[s]));
  const hinge = shanks.length ? [flag(turned.length === 0, turned.length
    ? `knee heading vs hinge: ${turned.map((s) => `${label(s)} ${quality[s]
      .hinge_heading_deviation_deg.toFixed(0)}°`).join(", ")}` : "knee heading: agrees with the hinge",
  `the shank's 9-axis heading relative to the thigh, against the knee hinge's (95th percentile; `
    + `flagged above ${HINGE_FLAG_DEG}°): a field turned at either module shows here even when `
    + "its strength and dip stayed put. Where flagged, read the green knee angles (heading from "
    + "the hinge) rather than the 9-axis rotation and adduction; the ankle below that shank "
    + "shares its heading, so its rotation is suspect too")] : [];
  const gapped = segs.filter((s) => quality[s].gaps);
  const longest = Math.max(0, ...gapped.map((s) => quality[s].longest_gap_s || 0));
  const reinit = gapped.filter((s) => quality[s].gaps_reinitialised);
  const gaps = gapped.length ? [flag(false, `gaps in time: ${gapped.map(label).join(", ")} `
    + `(longest ${secs(longest)})`, "time without data (a radio drop, counter gaps, a pause in the "
    + `logging): bridged by the gyroscope up to 0.1 s; after a longer one the orientation `
    + `started afresh from the accelerometer and magnetometer (${reinit.length ? reinit.map(label)
      .join(", ") : "none"}). Marked red on every time axis.\n${gapped.map((s) => `${label(s)}: `
      + `${segmentIssues(quality[s]).filter((t) => t.includes("gap")).join("")}`).join("\n")}`)] : [];
  // a module whose magnetometer heading the body contradicts: named, one flag each
  const checked = segs.filter((s) => quality[s].heading_check);
  const replaced = checked.filter((s) => headingContradiction(quality[s]));
  const headingTip = "each leg module's flexion axis, identified from walking, must point the "
    + "same way in the room as its neighbours' (a hinge knee, the ankle, the other leg). A "
    + "module far off (more than 45°) has a magnetometer heading the body contradicts: its "
    + "joints are computed with the heading the joint constraint gives (fusion/body_headings.py)";
  const headings = checked.length ? (replaced.length ? replaced.map((s) => {
    const text = `${label(s)}: ${headingContradiction(quality[s])}`;
    return h("span", { class: "flag bad heading-contradicted", "data-segment": s,
      title: `${text}.\n${headingTip}` }, "⚠ ", text);
  }) : [flag(true, "segment headings: agree with the body", headingTip)]) : [];
  return [
    flag(dropped === 0, `dropped frames: ${dropped}`),
    ...gaps,
    flag(invalid.length === 0, invalid.length ? `invalid samples: ${invalid.map(label).join(", ")}`
      : "invalid samples: none", invalid.map((s) => `${label(s)}: ${segmentIssues(quality[s])
      .join("; ")}`).join("\n")),
    flag(still.length === segs.length, `still period: ${still.length}/${segs.length} modules`,
      segs.filter((s) => !quality[s].still_period_found).map(label).join(", ") || "found on all"),
    ...magnetic,
    ...hinge,
    ...headings,
  ];
}

/** A module without a gyroscope whose orientation is the file's own (`orientation_source`
 *  "vendor"): none of this project's fusion ran on it. */
export function isVendor(q) { return Boolean(q && q.orientation_source === "vendor"); }

/** What a fusion row of a vendor-orientation module says instead of an empty cell. */
export function notApplicable(refName) {
  return `not applicable — orientation from the ${refName || "vendor's filter"} as recorded`;
}
