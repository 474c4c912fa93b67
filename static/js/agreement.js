// Agreement: "can I trust these angles?" — Bland–Altman panels beside the RMSE table, in two
// views: the paper's per-segment Euler angles (Eq. 10), or the joint angles a clinician reads
// ("how well does the knee agree?" is the Joints view, filtered to the knee). Each view is
// drawn the first time it is shown: Plotly sizes a hidden plot wrongly.
import { getJSON } from "./api.js";
import { h } from "./dom.js";
import { SEGMENTS, AXES, AXIS_LABEL, JOINTS, JOINT_KINDS, COLUMN_LABEL, label, sideOf,
  columnsOf, kindOf, referenceName } from "./conventions.js";
import { purge, isDrawn } from "./plots.js";
import { drawBA, BA_HEIGHT } from "./ba_plot.js";
import { renderTable, focusTable, jointSegments } from "./rmse_table.js";
import { isVendor, notApplicable } from "./quality.js";

const BA_POINTS = 1500;
const FOCUSED_HEIGHT = 230;  // one joint kind: two rows, room for taller panels
// column heads of the joint grid: the three angles of hip/knee and of the ankle, in order
const ANGLE_HEADS = ["flexion / dorsiflexion", "adduction / inversion", "internal rotation"];

export function agreementTab(ctx) {
  const { id, session } = ctx;
  const refName = referenceName(session.reference);
  const quality = session.quality || {};
  // modules without a gyroscope: their orientation is the vendor's own, nothing to compare
  const vendor = SEGMENTS.filter((s) => isVendor(quality[s]));
  const na = notApplicable(refName);
  const offsets = h("p", { class: "muted small", id: "heading-offsets", hidden: true });
  const status = h("p", { class: "muted small", role: "status" }, "Loading agreement…");
  const table = h("table", { id: "rmse-table", class: "data-table compact rmse" });
  const views = {
    segments: segmentView(vendor, na),
    joints: jointView(vendor, na),
  };
  const viewButtons = [["segments", "Segments (Eq. 10)"], ["joints", "Joints"]].map(([key, text]) =>
    h("button", { type: "button", role: "tab", class: "subtab ba-view", id: `ba-view-${key}`,
      "data-view": key, "aria-selected": "false", onclick: () => show(key) }, text));
  const kindButtons = ["all", ...JOINT_KINDS].map((k) => h("button", { type: "button",
    class: "chip ba-kind", "data-kind": k, "aria-pressed": String(k === "all"),
    onclick: () => filter(k) }, k === "all" ? "All joints" : label(k)));
  const kindBar = h("span", { class: "chips", role: "group", "aria-label": "Show joint", hidden: true },
    kindButtons);
  const el = h("div", { class: "tab-panel agreement" },
    h("section", { class: "ba-section" },
      h("div", { class: "ba-head" },
        h("h2", {}, "Bland–Altman: algorithm − reference (deg)"),
        h("div", { class: "subtabs", role: "tablist", "aria-label": "Agreement of" }, viewButtons),
        kindBar),
      h("p", { class: "muted small", id: "agreement-reference" }, "x: mean of the two, y: "
        + "difference. Solid line: bias; dashed: 95 % limits of agreement; shaded: their 95 % "
        + "confidence intervals. "
        + (refName ? `Reference: the ${refName} through the same alignment.`
          : "This recording has no reference: there is nothing to compare with.")
        + (vendor.length ? ` ${vendor.length === SEGMENTS.length ? "Every module"
          : vendor.map(label).join(", ")}: ${na} (no gyroscope, so none of our fusion ran).` : "")),
      offsets, status, views.segments.el, views.joints.el),
    h("section", { class: "rmse-section" }, h("h2", {}, "RMSE and limits of agreement"), table));

  let data = null;
  let loading = null;
  let active = null;
  let kind = "all";

  async function load() {
    try { data = await getJSON(`/api/sessions/${id}/agreement?points=${BA_POINTS}`); } catch (e) {
      status.textContent = `Agreement not available: ${e.message}`;
      status.className = "error-text";
      return;
    }
    const ag = data.agreement || {};
    status.textContent = ag.frame ? `Frame: ${ag.frame}.` : "";
    renderTable(table, ag, data.quality || quality, refName);
    headingOffsets(ag);
  }

  // a reference with its own heading (the Xsens filter's magnetometers): its heading and ours
  // differ by a constant per sensor, removed for the segment agreement and listed here
  function headingOffsets(ag) {
    const segs = SEGMENTS.filter((s) => ag.segments && ag.segments[s]
      && typeof ag.segments[s].heading_offset_deg === "number");
    if (!(session.reference && session.reference.has_magnetometer) || !segs.length) return;
    offsets.hidden = false;
    offsets.replaceChildren(`The ${refName} has its own heading reference: each sensor's `
      + "constant heading offset to ours was removed for the segment agreement (",
    ...segs.flatMap((s, i) => [i ? ", " : "", h("span", { class: "heading-offset-item",
      "data-segment": s }, `${label(s)} ${fmtDeg(ag.segments[s].heading_offset_deg)}`)]),
    `); the joint agreement compares the ${refName}'s joint angles as they are.`);
  }

  async function show(key) {
    active = key;
    for (const b of viewButtons) {
      const on = b.dataset.view === key;
      b.classList.toggle("active", on);
      b.setAttribute("aria-selected", String(on));
    }
    kindBar.hidden = key !== "joints";
    for (const [k, v] of Object.entries(views)) v.el.hidden = k !== key;
    focusTable(table, key, kind);
    if (!loading) loading = load();
    await loading;
    if (data) await views[key].draw(data);
  }

  function filter(k) {
    kind = k;
    for (const b of kindButtons) b.setAttribute("aria-pressed", String(b.dataset.kind === k));
    views.joints.filter(k);
    focusTable(table, "joints", k);
  }

  return {
    el,
    async show() { await show(active || "segments"); },
    hide() {}, onTime() {}, onTimeline() {},
    destroy() { Object.values(views).forEach((v) => v.destroy()); },
  };
}

/** A grid of panels drawn once, on first show; `resize` after being hidden and shown. */
function panelGrid(cls, panels) {
  const grid = h("div", { class: `ba-grid ${cls}` });
  for (const p of panels) {
    p.div = h("div", { class: p.cls, ...p.attrs });
    p.fig = h("figure", { class: `plot-cell side-${sideOf(p.name)}`, "data-joint-kind": p.kind },
      h("figcaption", {}, h("strong", {}, p.title)), p.div);
    grid.append(p.fig);
  }
  let drawn = false;
  return {
    el: grid,
    async draw(data, statsOf) {
      if (drawn) { // a resize while hidden is not seen by Plotly: catch up now
        for (const p of panels) if (isDrawn(p.div) && !p.fig.hidden) window.Plotly.Plots.resize(p.div);
        return;
      }
      drawn = true;
      const pts = data.bland_altman_points || {};
      await Promise.all(panels.map((p) => drawBA(p.div, { name: p.name, st: statsOf(data.agreement || {}, p),
        p: pts[p.name] && pts[p.name][p.col], empty: p.empty }, p.height || BA_HEIGHT)));
    },
    destroy() { for (const p of panels) purge(p.div); },
  };
}

const fmtDeg = (x) => `${x < 0 ? "−" : ""}${Math.abs(x).toFixed(1)}°`;
// the words a vendor-orientation module's empty panel shows, in two lines (a narrow panel)
// (Plotly reads a little markup in annotations: the name is escaped first)
const naLines = (na) => na.replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;")
  .replace(" — ", " —<br>").replace(/ as recorded$/, "<br>as recorded");

function segmentView(vendor = [], na = "") {
  const panels = SEGMENTS.flatMap((seg) => AXES.map((axis) => ({ name: seg, col: axis,
    title: `${label(seg)} — ${AXIS_LABEL[axis]}`, cls: "ba-plot",
    empty: vendor.includes(seg) ? naLines(na) : undefined,
    attrs: { "data-segment": seg, "data-axis": axis } })));
  const grid = panelGrid("ba-segments", panels);
  return { el: grid.el, destroy: grid.destroy,
    draw: (data) => grid.draw(data, (ag, p) => {
      const s = ag.segments && ag.segments[p.name];
      return s && s.axes ? s.axes[p.col] : null;
    }) };
}

// rows: left and right of one joint next to each other (hip, hip, knee, knee, …), columns:
// the three angles — the same reading order as a clinical gait report
function jointView(vendor = [], na = "") {
  const order = JOINT_KINDS.flatMap((k) => ["left", "right"].map((s) => `${s}_${k}`));
  const vendorJoint = (j) => jointSegments(j).some((s) => vendor.includes(s));
  const panels = order.flatMap((j) => columnsOf(j).map((c) => ({ name: j, col: c, kind: kindOf(j),
    title: `${label(j)} — ${COLUMN_LABEL[c]}`, cls: "ba-joint-plot",
    empty: vendorJoint(j) ? naLines(na) : undefined,
    attrs: { "data-joint": j, "data-angle": c } })));
  const grid = panelGrid("ba-joints", panels);
  const heads = ANGLE_HEADS.map((t) => h("div", { class: "col-head" }, `${t} (deg)`));
  const el = h("div", { class: "ba-joints-view" }, h("div", { class: "ba-grid ba-angle-heads" }, heads), grid.el);
  const note = h("p", { class: "muted small", id: "joint-ba-note" });
  el.append(note);
  return {
    el,
    destroy: grid.destroy,
    async draw(d) {
      const pts = d.bland_altman_points || {};
      note.textContent = JOINTS.some((j) => pts[j]) ? "" : "This server gives joint statistics "
        + "only (no Bland–Altman points): see the table.";
      await grid.draw(d, (ag, p) => (ag.joints && ag.joints[p.name] ? ag.joints[p.name][p.col] : null));
    },
    /** Show one joint kind (taller panels) or all of them. */
    filter(k) {
      const height = k === "all" ? BA_HEIGHT : FOCUSED_HEIGHT;
      for (const p of panels) {
        p.fig.hidden = k !== "all" && p.kind !== k;
        p.height = height;
        if (p.fig.hidden || !isDrawn(p.div)) continue;
        // height is the layout's own; the width follows the (possibly changed) grid cell
        if (p.div.layout.height !== height) window.Plotly.relayout(p.div, { height });
        window.Plotly.Plots.resize(p.div);
      }
    },
  };
}
