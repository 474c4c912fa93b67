// The RMSE table beside the Bland–Altman panels: per segment axis and per joint angle the
// RMSE, bias with its CI, limits of agreement and n (effective n: strides, not samples),
// with the modules' quality flags beside the names they qualify.
import { h } from "./dom.js";
import { SEGMENTS, AXES, AXIS_LABEL, JOINTS, MODULE_OF, COLUMN_SHORT, label, sideOf, fmt,
  columnsOf, kindOf } from "./conventions.js";
import { segmentIssues, warnMark, isVendor, notApplicable } from "./quality.js";

/** `na`: why there are no statistics when it is known ("not applicable — …"). */
function statCells(st, na = null) {
  if (!st && na) return [h("td", { colspan: 4, class: "muted not-applicable" }, na)];
  if (!st) return [h("td", { colspan: 4, class: "muted" }, "not computable")];
  const ci = (c) => (Array.isArray(c) ? ` [${fmt(c[0], 2)}, ${fmt(c[1], 2)}]` : "");
  return [
    h("td", { class: "num" }, fmt(st.rmse, 2)),
    h("td", { class: "num", title: st.bias_ci ? `95 % CI${ci(st.bias_ci)}` : "" }, fmt(st.bias, 2),
      st.bias_ci ? h("span", { class: "muted ci" }, ci(st.bias_ci)) : null),
    h("td", { class: "num", title: st.ci_method || "" }, `${fmt(st.loa_low, 2)} … ${fmt(st.loa_high, 2)}`),
    h("td", { class: "num", title: st.n_eff ? `effective n ${fmt(st.n_eff, 1)}` : "" },
      st.n ?? "—", st.n_eff ? h("span", { class: "muted" }, ` (${fmt(st.n_eff, 0)})`) : null),
  ];
}

// a joint inherits the flags of both its segments' modules
export function jointSegments(j) {
  const [side, kind] = j.split("_");
  return { hip: ["pelvis", `${side}_thigh`], knee: [`${side}_thigh`, `${side}_shank`],
    ankle: [`${side}_shank`, `${side}_foot`] }[kind];
}

/** `refName`: the reference as the page names it (the vendor-orientation rows say it). */
export function renderTable(table, ag, quality, refName = null) {
  const head = h("thead", {}, h("tr", {}, ["", "", "RMSE", "bias [95 % CI]", "LoA low … high",
    "n (eff.)"].map((c) => h("th", { scope: "col" }, c))));
  const segBody = h("tbody", { "data-kind": "segments" },
    h("tr", { class: "group" }, h("th", { colspan: 6 }, "Segments (Euler, paper Eq. 10, deg)")));
  for (const seg of SEGMENTS) {
    const sg = (ag.segments || {})[seg];
    const issues = segmentIssues(quality[seg]);
    const na = isVendor(quality[seg]) ? notApplicable(refName) : null;
    const offset = sg && typeof sg.heading_offset_deg === "number" ? sg.heading_offset_deg : null;
    AXES.forEach((axis, i) => {
      segBody.append(h("tr", { class: `side-${sideOf(seg)}`, "data-segment": seg, "data-axis": axis },
        i === 0 ? h("th", { scope: "row", rowspan: 3, class: "seg-name" }, label(seg),
          h("span", { class: "muted" }, ` ${MODULE_OF[seg]}`), " ", warnMark(issues, label(seg)),
          sg && Number.isFinite(sg.geodesic_rmse_deg) ? h("div", { class: "muted small" },
            `geodesic ${fmt(sg.geodesic_rmse_deg, 2)}°`) : null,
          offset !== null ? h("div", { class: "muted small heading-offset",
            title: "the reference's constant heading offset to ours, removed before comparing" },
          `heading offset removed: ${fmt(offset, 1).replace("-", "−")}°`) : null) : null,
        h("td", {}, AXIS_LABEL[axis]), statCells(sg && sg.axes && sg.axes[axis], na)));
    });
  }
  const jointBody = h("tbody", { "data-kind": "joints" },
    h("tr", { class: "group" }, h("th", { colspan: 6 }, "Joint angles (deg)")));
  for (const j of JOINTS) {
    const js = (ag.joints || {})[j];
    const issues = jointSegments(j).flatMap((s) => segmentIssues(quality[s]).map((x) => `${label(s)}: ${x}`));
    // a joint between vendor-orientation modules: its angles are the vendor's, nothing to compare
    const na = jointSegments(j).some((s) => isVendor(quality[s])) ? notApplicable(refName) : null;
    columnsOf(j).forEach((c, i) => {
      jointBody.append(h("tr", { class: `side-${sideOf(j)}`, "data-joint": j, "data-column": c,
        "data-joint-kind": kindOf(j) },
      i === 0 ? h("th", { scope: "row", rowspan: 3, class: "seg-name" }, label(j), " ",
        warnMark(issues)) : null,
      h("td", {}, COLUMN_SHORT[c]), statCells(js && js[c], na)));
    });
  }
  table.replaceChildren(head, segBody, jointBody);
}

/** Put the group the panels show first; dim the joints the panels do not show. */
export function focusTable(table, view, kind) {
  const body = table.querySelector(`tbody[data-kind="${view}"]`);
  if (body && table.tBodies[0] !== body) table.insertBefore(body, table.tBodies[0]);
  for (const tr of table.querySelectorAll("tr[data-joint-kind]")) {
    tr.classList.toggle("dimmed", view === "joints" && kind !== "all" && tr.dataset.jointKind !== kind);
  }
  const scroller = table.closest(".rmse-section");
  if (scroller) scroller.scrollTop = 0;
}
