// What was imported, on the session page: which sensor went to which segment (device, module,
// file), which files were left out and why, and the importer's warnings. The owner of an
// Xsens session can change the mapping: the kept upload is imported again and analysed
// again; the session keeps its id.
import { postJSON } from "./api.js";
import { h, clear } from "./dom.js";
import { SEGMENTS, MODULE_OF, label, sideOf } from "./conventions.js";
import { mappingTable, LEAVE_OUT } from "./sensor_mapping.js";

/** The collapsible "Imported: …" part of the header; null when the import said nothing. */
export function importPanel(s, { owner = false, onRemapped = () => {} } = {}) {
  const rep = s.import_report || {};
  const sensors = rep.sensors || {};
  const ignored = rep.ignored || [];
  const warnings = rep.warnings || [];
  const placed = SEGMENTS.filter((seg) => sensors[seg]);
  if (!placed.length && !ignored.length && !warnings.length) return null;

  const summary = [];
  if (placed.length) summary.push(`${placed.length} sensor(s) on segments`);
  if (ignored.length) summary.push(`${ignored.length} file(s) left out`);
  const body = h("div", { class: "import-body" });
  const details = h("details", { class: "import-details", id: "import-details" },
    h("summary", {}, `Imported: ${summary.join(", ") || "see the warnings"}`,
      warnings.length ? h("span", { class: "warn-count" }, ` · ⚠ ${warnings.length} import `
        + `warning${warnings.length > 1 ? "s" : ""}`) : null),
    body);

  function showFacts() {
    clear(body).append(
      placed.length ? h("section", {}, h("h3", {}, "Sensor → segment"),
        h("table", { class: "data-table compact", id: "import-sensors" },
          h("thead", {}, h("tr", {}, ["Segment", "Module", "Sensor", "File"]
            .map((c) => h("th", { scope: "col" }, c)))),
          h("tbody", {}, placed.map((seg) => h("tr", { class: `side-${sideOf(seg)}`,
            "data-segment": seg, "data-device": sensors[seg].device_id },
          h("th", { scope: "row" }, label(seg)), h("td", {}, sensors[seg].module || MODULE_OF[seg]),
          h("td", {}, sensors[seg].device_id), h("td", { class: "file" }, sensors[seg].file)))))) : null,
      ignored.length ? h("section", {}, h("h3", {}, "Left out"),
        h("table", { class: "data-table compact", id: "import-ignored" },
          h("thead", {}, h("tr", {}, ["File", "Sensor", "Why"].map((c) => h("th", { scope: "col" }, c)))),
          h("tbody", {}, ignored.map((x) => h("tr", { "data-device": x.device_id },
            h("td", { class: "file" }, x.file), h("td", {}, x.device_id), h("td", {}, x.reason)))))) : null,
      warnings.length ? h("section", {}, h("h3", {}, "Import warnings"),
        h("ul", { class: "import-warnings", id: "import-warnings" }, warnings.map((w) => h("li", {}, w))))
        : null,
      owner && s.remappable ? h("section", {}, h("button", { type: "button", class: "button",
        id: "remap-open", onclick: showEditor }, "Change mapping…")) : null);
  }

  function showEditor() {
    const files = {};
    for (const seg of placed) files[sensors[seg].device_id] = [sensors[seg].file];
    for (const x of ignored) (files[x.device_id] = files[x.device_id] || []).push(x.file);
    const current = rep.mapping || Object.fromEntries(placed.map((seg) => [sensors[seg].device_id, seg]));
    const devices = Object.keys(files).sort().map((dev) => ({ device_id: dev, files: files[dev],
      segment: current[dev] || LEAVE_OUT }));
    const table = mappingTable(devices, { id: "remap" });
    const problem = h("p", { class: "error-text", id: "remap-problem", role: "alert", hidden: true });
    const go = h("button", { type: "button", class: "button primary", id: "remap-apply" },
      "Re-analyse with this mapping");
    go.addEventListener("click", async () => {
      const wrong = table.problem("Nothing was changed.");
      problem.hidden = !wrong;
      problem.textContent = wrong || "";
      if (wrong) return;
      go.disabled = true;
      try {
        await postJSON(`/api/sessions/${s.id}/mapping`, { mapping: table.value() }, "PUT");
      } catch (e) {
        problem.hidden = false;
        problem.textContent = `The mapping was refused (nothing was changed): ${e.message}`;
        go.disabled = false;
        return;
      }
      onRemapped();
    });
    clear(body).append(h("section", {}, h("h3", {}, "Change the sensor → segment mapping"),
      h("p", { class: "muted small" }, "The kept upload is imported again with this mapping "
        + "and analysed again."),
      table.el, problem, h("div", { class: "button-row" }, go,
        h("button", { type: "button", class: "button", id: "remap-cancel", onclick: showFacts },
          "Cancel"))));
  }

  showFacts();
  return details;
}
