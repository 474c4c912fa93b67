// The collapsible legend: per joint and side, the unit and which direction is positive.
// Conventions come from fusion/conventions.py: same sign on both sides (ISB JCS).
import { h } from "./dom.js";
import { JOINTS, COLOURS, columnsOf, COLUMN_LABEL, COLUMN_NEGATIVE, label, sideOf,
  referenceName } from "./conventions.js";

/** `reference`: the session's ({name, …} or null: the recording has none). */
export function legend(reference = null) {
  const ref = referenceName(reference);
  const rows = JOINTS.map((j) => h("tr", { class: `side-${sideOf(j)}` },
    h("th", { scope: "row" }, h("span", { class: "swatch", style: { background: COLOURS[sideOf(j)] } }),
      label(j)),
    columnsOf(j).map((c) => h("td", {}, `${COLUMN_LABEL[c]} +`,
      h("span", { class: "muted" }, ` (${COLUMN_NEGATIVE[c]} −)`)))));
  return h("details", { class: "legend", id: "legend" },
    h("summary", {}, "Legend: colours, units, signs"),
    h("div", { class: "legend-body" },
      h("p", {}, h("span", { class: "swatch", style: { background: COLOURS.left } }), "Left  ",
        h("span", { class: "swatch", style: { background: COLOURS.right } }), "Right  ",
        h("span", { class: "swatch", style: { background: COLOURS.pelvis } }), "Pelvis — the same "
        + "colours in the plots, tables and 3D view."),
      h("p", {}, "All angles in degrees (deg). Joint angles: joint coordinate system "
        + "(ISB), distal segment relative to proximal; zero in the standing calibration "
        + "posture. Positive directions are the same on both sides:"),
      h("table", { class: "data-table compact" },
        h("thead", {}, h("tr", {}, h("th", {}, "Joint"), h("th", {}, "angle 1"),
          h("th", {}, "angle 2"), h("th", {}, "angle 3"))), h("tbody", {}, rows)),
      h("p", {}, "Line styles: solid = flexion / dorsiflexion, dashed = adduction / inversion, "
        + "dotted = internal rotation. Segment Euler angles (paper Eq. 10): x roll, y pitch, "
        + "z yaw of each module in the body panel frame (X anterior, Y left, Z up)."),
      h("p", {}, "Segments tab: solid = algorithm (double-stage fusion), "
        + (ref ? `amber dashed = the ${ref} (reference). ` : "no reference in this recording. ")
        + "Grey bands: still periods. Purple dotted lines: event markers.")));
}
