// Names, colours and sign conventions shared by every view: one place, so a left thigh is the
// same blue and the same words on the sessions list, the plots, the tables and the 3D view.

// Exactly the colours the lead's 3D scene uses, so plot and model read as one picture.
export const COLOURS = { left: "#2b6cb0", right: "#c53030", pelvis: "#4a5568" };
// The recording's reference (the suit's DMP, a vendor filter …): amber, dashed — apart from
// the blue, red and grey of the estimate by hue and lightness (a near-black reference vanished
// against the pelvis grey) and by dash.
export const REFERENCE_COLOUR = "#d69e2e";
// SensorConfig.reference_name → the words the page uses; any other name is shown as it is
const REFERENCE_WORDS = { DMP: "on-chip DMP", Xsens: "Xsens filter", truth: "ground truth" };

/** The session's reference ({name, has_magnetometer} or null) named for the page:
 * "Xsens filter", "on-chip DMP" …; null when the recording has none. */
export function referenceName(ref) {
  if (!ref) return null;
  return REFERENCE_WORDS[ref.name] || ref.name || "reference";
}

export const SEGMENTS = ["pelvis", "left_thigh", "left_shank", "left_foot",
  "right_thigh", "right_shank", "right_foot"];
export const MODULE_OF = Object.fromEntries(SEGMENTS.map((s, i) => [s, `M${i + 1}`]));
export const SEGMENT_OF_MODULE = Object.fromEntries(SEGMENTS.map((s, i) => [`M${i + 1}`, s]));

export const AXES = ["x_roll", "y_pitch", "z_yaw"];
export const AXIS_LABEL = { x_roll: "x roll", y_pitch: "y pitch", z_yaw: "z yaw" };

// Rows hip/knee/ankle × columns left/right reads like a clinical gait report.
export const JOINT_KINDS = ["hip", "knee", "ankle"];
export const JOINTS = ["left_hip", "left_knee", "left_ankle", "right_hip", "right_knee",
  "right_ankle"];
export const JOINT_COLUMNS = {
  hip: ["flexion", "adduction", "internal_rotation"],
  knee: ["flexion", "adduction", "internal_rotation"],
  ankle: ["dorsiflexion", "inversion", "internal_rotation"],
};
export const COLUMN_LABEL = {
  flexion: "flexion", adduction: "adduction", internal_rotation: "internal rotation",
  dorsiflexion: "dorsiflexion", inversion: "inversion",
};
// Plot captions are one line in a half-width cell: the long name is in the legend and title.
export const COLUMN_SHORT = { ...COLUMN_LABEL, internal_rotation: "int. rotation" };
// The opposite direction of each positive angle, for the legend ("flexion + / extension −").
export const COLUMN_NEGATIVE = {
  flexion: "extension", adduction: "abduction", internal_rotation: "external rotation",
  dorsiflexion: "plantarflexion", inversion: "eversion",
};
// The three angles of one joint share the side colour; line style tells them apart.
export const COLUMN_DASH = ["solid", "dash", "dot"];
// The knees by the hinge constraint (no magnetometer for the shank's heading), thin, beside
// the 9-axis lines: the Overview's recorded plots and the live view's.
export const HINGE_COLOUR = "#2f855a";

export function sideOf(name) {
  if (name.startsWith("left")) return "left";
  if (name.startsWith("right")) return "right";
  return "pelvis";
}
export function colourOf(name) { return COLOURS[sideOf(name)]; }
export function kindOf(joint) { return joint.split("_")[1]; }
export function columnsOf(joint) { return JOINT_COLUMNS[kindOf(joint)]; }

/** "left_thigh" → "Left thigh": the words Left/Right always appear, never colour alone. */
export function label(name) {
  const s = name.replace(/_/g, " ");
  return s.charAt(0).toUpperCase() + s.slice(1);
}
/** "Left knee — flexion / adduction / internal rotation" (clinical naming). */
export function jointTitle(joint) {
  return `${label(joint)} — ${columnsOf(joint).map((c) => COLUMN_LABEL[c]).join(" / ")}`;
}
export function fmt(x, digits = 1) {
  if (x === null || x === undefined || !Number.isFinite(x)) return "—";
  const s = x.toFixed(digits);
  return /^-0\.?0*$/.test(s) ? s.slice(1) : s;  // "-0.0" reads like a sign error
}
/** "flexion / adduction / int. rotation": the short angle list of a plot caption. */
export function jointAngles(joint) { return columnsOf(joint).map((c) => COLUMN_SHORT[c]).join(" / "); }
