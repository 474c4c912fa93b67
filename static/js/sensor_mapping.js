// Which sensor sat on which segment: one row per Xsens device (its files, what they carry,
// where the offered segment came from) with a segment selector or "leave out". The upload
// card and the session page's "Change mapping" use the same table and the same check, which
// refuses two sensors on one segment before anything is sent (the server refuses it too).
import { h } from "./dom.js";
import { SEGMENTS, label } from "./conventions.js";

export const LEAVE_OUT = "ignore";
const SOURCE_WORDS = {
  "myIMUMappings.xml": "from myIMUMappings.xml",
  "previous upload": "as in your previous upload",
  "file name": "module id in the file name",
  current: "as now",
};

/** `devices`: [{device_id, files, signals?, segment ("pelvis" … | "ignore" | null), source?,
 * name_in_model?}]. Returns {el, value(), problem(tail)}. */
export function mappingTable(devices, { id = "sensor-mapping" } = {}) {
  const selects = [];
  const rows = devices.map((d) => {
    const sel = h("select", { "data-device": d.device_id, id: `${id}-${d.device_id}`,
      "aria-label": `Segment of sensor ${d.device_id}` },
    h("option", { value: "" }, "choose…"),
    SEGMENTS.map((s) => h("option", { value: s }, label(s))),
    h("option", { value: LEAVE_OUT }, "leave out"));
    sel.value = d.segment || "";
    selects.push(sel);
    const why = d.source ? SOURCE_WORDS[d.source] || d.source : "";
    const model = d.name_in_model ? ` (${d.name_in_model})` : "";
    return h("tr", { "data-device": d.device_id },
      h("th", { scope: "row" }, h("span", { class: "device-id" }, d.device_id),
        h("span", { class: "file muted small" }, (d.files || []).join(", "),
          d.signals && d.signals.length ? ` · ${d.signals.join(", ")}` : "")),
      h("td", {}, sel, why || model ? h("span", { class: "muted small" }, why + model) : null));
  });
  const table = h("table", { class: "data-table compact mapping-table", id },
    h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Sensor and file"),
      h("th", { scope: "col" }, "Segment"))),
    h("tbody", {}, rows));

  function value() {
    return Object.fromEntries(selects.map((s) => [s.dataset.device, s.value]));
  }
  function mark() {  // the rows that share a segment, while the user chooses
    const shared = sharedSegments(value());
    for (const s of selects) s.classList.toggle("conflict", shared.has(s.value));
  }
  for (const s of selects) s.addEventListener("change", mark);
  mark();
  return { el: table, value, problem: (tail) => mappingProblem(value(), tail) };
}

function sharedSegments(mapping) {
  const count = {};
  for (const seg of Object.values(mapping)) {
    if (seg && seg !== LEAVE_OUT) count[seg] = (count[seg] || 0) + 1;
  }
  return new Set(Object.keys(count).filter((s) => count[s] > 1));
}

/** What is wrong with `mapping` (device → segment | "ignore" | ""), in words ending in
 * `tail`; null if fine. */
export function mappingProblem(mapping, tail = "Nothing was uploaded.") {
  const entries = Object.entries(mapping);
  const open = entries.filter(([, s]) => !s).map(([d]) => d);
  const shared = [...sharedSegments(mapping)].map((seg) => `${label(seg).toLowerCase()}: `
    + entries.filter(([, s]) => s === seg).map(([d]) => d).join(" and "));
  if (shared.length) {
    return `Two sensors on one segment — ${shared.join("; ")}. Each segment takes one sensor: `
      + `choose another segment or leave one out. ${tail}`;
  }
  if (open.length) {
    return `Choose a segment, or "leave out", for ${open.join(", ")}. ${tail}`;
  }
  if (!entries.some(([, s]) => s !== LEAVE_OUT)) {
    return `Every sensor is left out: choose a segment for at least one. ${tail}`;
  }
  return null;
}
