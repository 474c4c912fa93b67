// Agreement: "can I trust these angles?" — Bland–Altman per segment and axis (bias, limits of
// agreement, their confidence intervals as bands) beside the RMSE table, flags beside numbers.
import { getJSON } from "./api.js";
import { h } from "./dom.js";
import { SEGMENTS, AXES, AXIS_LABEL, JOINTS, MODULE_OF, COLUMN_LABEL, colourOf, label, sideOf,
  fmt, columnsOf } from "./conventions.js";
import { draw, PLOT_CONFIG, FONT, purge } from "./plots.js";
import { segmentIssues, warnMark } from "./quality.js";

const BA_POINTS = 1500;

export function agreementTab(ctx) {
  const { id, session } = ctx;
  const status = h("p", { class: "muted", role: "status" }, "Loading agreement…");
  const baGrid = h("div", { class: "ba-grid" });
  const jointNote = h("p", { class: "muted small", id: "joint-ba-note" });
  const table = h("table", { id: "rmse-table", class: "data-table compact rmse" });
  const el = h("div", { class: "tab-panel agreement" },
    h("section", { class: "ba-section" },
      h("h2", {}, "Bland–Altman: algorithm − reference (deg)"),
      h("p", { class: "muted small" }, "x: mean of the two, y: difference. Solid line: bias; "
        + "dashed: 95 % limits of agreement; shaded: their 95 % confidence intervals."),
      status, baGrid, jointNote),
    h("section", { class: "rmse-section" }, h("h2", {}, "RMSE and limits of agreement"), table));
  const plots = [];
  let drawn = false;

  async function build() {
    let data;
    try { data = await getJSON(`/api/sessions/${id}/agreement?points=${BA_POINTS}`); } catch (e) {
      status.textContent = `Agreement not available: ${e.message}`;
      status.className = "error-text";
      return;
    }
    const ag = data.agreement || {};
    const quality = data.quality || session.quality || {};
    const pts = data.bland_altman_points || {};
    status.textContent = ag.frame ? `Frame: ${ag.frame}.` : "";
    // segments × axes, then joints × columns when the server gives their points
    const panels = [];
    for (const seg of SEGMENTS) {
      for (const axis of AXES) {
        const st = ag.segments && ag.segments[seg] && ag.segments[seg].axes
          ? ag.segments[seg].axes[axis] : null;
        panels.push({ name: seg, col: axis, title: `${label(seg)} — ${AXIS_LABEL[axis]}`,
          st, p: pts[seg] && pts[seg][axis], attrs: { "data-segment": seg, "data-axis": axis } });
      }
    }
    const jointPts = JOINTS.filter((j) => pts[j]);
    for (const j of jointPts) {
      for (const c of columnsOf(j)) {
        panels.push({ name: j, col: c, title: `${label(j)} — ${COLUMN_LABEL[c]}`,
          st: ag.joints && ag.joints[j] && ag.joints[j][c], p: pts[j][c],
          attrs: { "data-joint": j, "data-column": c } });
      }
    }
    jointNote.textContent = jointPts.length ? "" : "Joint angles: the server gives statistics "
      + "only (no Bland–Altman points); see the table.";
    for (const panel of panels) {
      const div = h("div", { class: "ba-plot", ...panel.attrs });
      baGrid.append(h("figure", { class: `plot-cell side-${sideOf(panel.name)}` },
        h("figcaption", {}, h("strong", {}, panel.title)), div));
      plots.push(div);
    }
    await Promise.all(panels.map((panel, i) => drawBA(plots[i], panel)));
    renderTable(table, ag, quality);
  }

  return {
    el,
    async show() { if (!drawn) { drawn = true; await build(); } },
    hide() {}, onTime() {}, onTimeline() {},
    destroy() { plots.forEach(purge); },
  };
}

function drawBA(el, { name, st, p }) {
  const colour = colourOf(name);
  const traces = p && p.mean ? [{ type: "scatter", mode: "markers", x: p.mean, y: p.diff,
    marker: { color: colour, size: 3, opacity: 0.45 }, hovertemplate: "mean %{x:.1f}°, "
    + "diff %{y:.2f}°<extra></extra>" }] : [];
  const shapes = [];
  const hline = (y, dash) => {
    if (y === null || y === undefined) return;
    shapes.push({ type: "line", xref: "paper", x0: 0, x1: 1, y0: y, y1: y,
      line: { color: "#1a202c", width: dash ? 1 : 1.5, dash: dash ? "dash" : "solid" } });
  };
  const band = (ci) => {
    if (!Array.isArray(ci) || ci[0] === null || ci[1] === null) return;
    shapes.push({ type: "rect", xref: "paper", x0: 0, x1: 1, y0: ci[0], y1: ci[1],
      fillcolor: "rgba(74, 85, 104, 0.09)", line: { width: 0 }, layer: "below" });
  };
  if (st) {
    band(st.bias_ci); band(st.loa_low_ci); band(st.loa_high_ci);
    hline(st.bias, false); hline(st.loa_low, true); hline(st.loa_high, true);
  }
  const layout = {
    height: 170, font: FONT, showlegend: false, hovermode: "closest",
    paper_bgcolor: "#ffffff", plot_bgcolor: "#ffffff",
    margin: { l: 46, r: 8, t: 6, b: 32 },
    xaxis: { title: { text: "mean (deg)", standoff: 2 }, gridcolor: "#edf2f7", zeroline: false },
    yaxis: { title: { text: "diff (deg)", standoff: 2 }, gridcolor: "#edf2f7", zeroline: false },
    shapes,
  };
  if (!traces.length) {
    layout.annotations = [{ text: "no points", xref: "paper", yref: "paper", x: 0.5, y: 0.5,
      showarrow: false, font: { color: "#718096" } }];
  }
  return draw(el, traces, layout, { ...PLOT_CONFIG, modeBarButtons: [["zoom2d", "resetScale2d",
    "toImage"]] });
}

function statCells(st) {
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

function renderTable(table, ag, quality) {
  const head = h("thead", {}, h("tr", {}, ["", "", "RMSE", "bias [95 % CI]", "LoA low … high",
    "n (eff.)"].map((c) => h("th", { scope: "col" }, c))));
  const segBody = h("tbody", { "data-kind": "segments" },
    h("tr", { class: "group" }, h("th", { colspan: 6 }, "Segments (Euler, deg)")));
  for (const seg of SEGMENTS) {
    const sg = (ag.segments || {})[seg];
    const issues = segmentIssues(quality[seg]);
    AXES.forEach((axis, i) => {
      segBody.append(h("tr", { class: `side-${sideOf(seg)}`, "data-segment": seg, "data-axis": axis },
        i === 0 ? h("th", { scope: "row", rowspan: 3, class: "seg-name" }, label(seg),
          h("span", { class: "muted" }, ` ${MODULE_OF[seg]}`), " ", warnMark(issues, label(seg)),
          sg && Number.isFinite(sg.geodesic_rmse_deg) ? h("div", { class: "muted small" },
            `geodesic ${fmt(sg.geodesic_rmse_deg, 2)}°`) : null) : null,
        h("td", {}, AXIS_LABEL[axis]), statCells(sg && sg.axes && sg.axes[axis])));
    });
  }
  const jointBody = h("tbody", { "data-kind": "joints" },
    h("tr", { class: "group" }, h("th", { colspan: 6 }, "Joint angles (deg)")));
  for (const j of JOINTS) {
    const js = (ag.joints || {})[j];
    // a joint inherits the flags of both its segments' modules
    const [side, kind] = j.split("_");
    const segs = { hip: ["pelvis", `${side}_thigh`], knee: [`${side}_thigh`, `${side}_shank`],
      ankle: [`${side}_shank`, `${side}_foot`] }[kind];
    const issues = segs.flatMap((s) => segmentIssues(quality[s]).map((x) => `${label(s)}: ${x}`));
    columnsOf(j).forEach((c, i) => {
      jointBody.append(h("tr", { class: `side-${side}`, "data-joint": j, "data-column": c },
        i === 0 ? h("th", { scope: "row", rowspan: 3, class: "seg-name" }, label(j), " ",
          warnMark(issues)) : null,
        h("td", {}, COLUMN_LABEL[c]), statCells(js && js[c])));
    });
  }
  table.replaceChildren(head, segBody, jointBody);
}
