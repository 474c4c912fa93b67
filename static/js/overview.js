// Overview: "how does this patient walk?" — the 3D model beside the six joints (rows hip /
// knee / ankle, columns Left / Right) and the numeric value of every joint angle at the cursor.
import { h } from "./dom.js";
import { JOINT_KINDS, JOINTS, COLUMN_LABEL, COLUMN_DASH, HINGE_COLOUR, colourOf, columnsOf, label, sideOf, fmt,
  jointAngles, jointTitle, referenceName } from "./conventions.js";
import { draw, timeLayout, seriesTraces, Cursors, LinkedZoom, valueAt, purge, isDrawn, timeShapes }
  from "./plots.js";
import { Viewer, viewerToggles } from "./viewer.js";
import { debounce } from "./dom.js";
import { SeriesSource } from "./series.js";
import { limitOf, isOutside, outsideWords, drawnYRange } from "./physiology.js";

export function overviewTab(ctx) {
  const { id, pb, joints } = ctx;
  // every joint line is drawn against its joint's physiological range (physiology.js)
  const ranges = ctx.session.physiological_range_deg || null;
  const limitsOf = (j) => (ranges ? (c) => limitOf(ranges, j, c) : null);
  // the knee flexion from the hinge constraint (no magnetometer): beside the 9-axis one, so a
  // disturbed shank's heading shows as the two disagreeing; analyses without it draw nothing
  const hinge = new SeriesSource(id, "constraint_knees");
  // … and the knee's adduction and rotation with the shank's heading from the hinge instead of
  // the room's field (the flexion of that method is the 9-axis one: not drawn twice)
  const hinge3d = new SeriesSource(id, "hinge_knees");
  const viewerBox = h("div", { class: "viewer-box" });
  const viewer = new Viewer(viewerBox, `/api/sessions/${id}/viewer`);
  const plots = {};
  const grid = h("div", { class: "joint-grid" },
    h("div", { class: "col-head side-left" }, "Left"), h("div", { class: "col-head side-right" }, "Right"),
    JOINT_KINDS.flatMap((k) => ["left", "right"].map((side) => {
      const j = `${side}_${k}`;
      const el = h("div", { class: "joint-plot", "data-joint": j, "data-side": side });
      plots[j] = el;
      return h("figure", { class: `plot-cell side-${side}` },
        h("figcaption", { title: jointTitle(j) }, h("strong", {}, label(j)), ` — ${jointAngles(j)}`), el);
    })));

  const empty = h("p", { class: "error-text", id: "joints-empty" });
  const readoutCells = {};
  const readoutTime = h("span", { id: "readout-time" }, "");
  const readout = h("table", { id: "readout", class: "data-table compact readout" },
    h("caption", {}, "Joint angles at the cursor (deg) ", readoutTime),
    // hip/knee name on top, the ankle's own name under it: no header breaks mid-phrase
    h("thead", {}, h("tr", {}, h("th", {}, "Joint"),
      h("th", {}, "Flexion +", h("span", { class: "sub" }, "ankle: dorsiflexion +")),
      h("th", {}, "Adduction +", h("span", { class: "sub" }, "ankle: inversion +")),
      h("th", {}, "Int. rotation +", h("span", { class: "sub" }, "all joints")))),
    h("tbody", {}, JOINTS.map((j) => h("tr", { class: `side-${sideOf(j)}` },
      h("th", { scope: "row" }, label(j)), columnsOf(j).map((c) => {
        const td = h("td", { "data-joint": j, "data-column": c }, "—");
        readoutCells[`${j}/${c}`] = td;
        return td;
      })))));

  const el = h("div", { class: "tab-panel overview" },
    h("section", { class: "overview-left" },
      viewerBox,
      viewerToggles(viewer, referenceName(ctx.session.reference)),
      h("p", { class: "caption" }, "The model walks in place: the pelvis stays at the origin, "
        + "so the legs' motion is easy to compare. Left blue, right red, pelvis grey."),
      readout),
    h("section", { class: "overview-right" }, empty,
      h("p", { class: "line-key" }, h("span", { class: "key solid" }), "flexion / dorsiflexion ",
        h("span", { class: "key dash" }), "adduction / inversion ",
        h("span", { class: "key dot" }), "internal rotation ",
        h("span", { class: "key-pair", title: "green, knees only: flexion from the thigh's and shank's gyros and "
          + "accelerometers alone (hinge constraint, Seel et al. 2014); adduction and rotation "
          + "with the shank's heading relative to the thigh from the hinge instead of the "
          + "magnetometer (after Laidig et al. 2017). Steel near either module cannot turn "
          + "them: where they part from the coloured lines, suspect the field." },
        h("span", { class: "key hinge" }), "knee from the hinge, no magnetometer")),
      grid));

  const cursors = new Cursors();
  let range = null;
  let drawn = false;
  let lastReadout = 0;

  const refetch = debounce(async (r) => {
    try {
      await Promise.all([joints.load(r), hinge.load(r).catch(() => null),
        hinge3d.load(r).catch(() => null)]);
    } catch (e) {
      console.warn("joints window", e); return;
    }
    if (range === r) render();
  }, 250);
  const zoom = new LinkedZoom((r) => { range = r; refetch(r); });

  function render() {
    const data = joints.current();
    return Promise.all(JOINTS.map((j) => {
      const s = data && data.series[j];
      const traces = seriesTraces(s, columnsOf(j), { colour: colourOf(j), dashes: COLUMN_DASH,
        names: columnsOf(j).map((c) => `${label(j)} ${COLUMN_LABEL[c]}`), width: [2, 1.4, 1.4],
        limits: limitsOf(j) });
      const hs = hinge.current() && hinge.current().series[j];
      if (hs) {
        traces.push(...seriesTraces(hs, ["flexion"], { colour: HINGE_COLOUR, width: 1.2,
          names: [`${label(j)} flexion, no magnetometer`], limits: limitsOf(j) }));
      }
      const h3 = hinge3d.current() && hinge3d.current().series[j];
      if (h3) {
        traces.push(...seriesTraces(h3, ["adduction", "internal_rotation"], { colour: HINGE_COLOUR,
          dashes: COLUMN_DASH.slice(1), width: 1.2, names: [`${label(j)} adduction, heading from the hinge`,
            `${label(j)} int. rotation, heading from the hinge`], limits: limitsOf(j) }));
      }
      const last = j.endsWith("ankle");
      // the axis spans what is drawn: an impossible value (not drawn) cannot stretch it.
      // Hover: the nearest point only — six lines' labels do not fit a small plot (Plotly
      // drops some, the × markers' explanation among them); the readout has every value
      return draw(plots[j], traces, { ...timeLayout({ t: pb.t, timeline: ctx.timeline, range,
        xTitle: last ? "time (s)" : "", yRange: ranges ? drawnYRange(traces) : null }),
      hovermode: "closest" });
    }));
  }

  function updateReadout(t) {
    readoutTime.textContent = `at ${t.toFixed(2)} s`;
    const series = joints.seriesAt(t);
    for (const j of JOINTS) {
      for (const c of columnsOf(j)) {
        const v = valueAt(series && series[j], c, t);
        const cell = readoutCells[`${j}/${c}`];
        const lim = ranges ? limitOf(ranges, j, c) : null;
        if (isOutside(lim, v)) {  // the number stays readable, flagged beside it
          const why = outsideWords(lim);
          cell.replaceChildren(fmt(v), " ", h("span", { class: "outside-flag", title: why,
            "aria-label": why, role: "img" }, "⚠"));
          cell.classList.add("outside");
          cell.title = why;
        } else if (cell.classList.contains("outside")) {
          cell.classList.remove("outside");
          cell.removeAttribute("title");
          cell.textContent = fmt(v);
        } else cell.textContent = fmt(v);
      }
    }
  }

  return {
    el,
    async show(t) {
      if (!drawn) {
        drawn = true;
        // older analyses have none: nothing drawn
        await Promise.all([hinge.loadFull().catch(() => null), hinge3d.loadFull().catch(() => null)]);
        const full = joints.current();
        if (joints.error || !full || !Object.keys(full.series || {}).length) {
          empty.textContent = joints.error ? `Joint angles not available: ${joints.error.message}`
            : "This session has no joint angles (see the analysis notes above).";
        }
        // zoom links are attached once the plots exist (Plotly adds .on to the element)
        render().then(() => {
          for (const j of JOINTS) {
            if (isDrawn(plots[j])) { zoom.add(plots[j]); cursors.add(plots[j]); }
          }
        });
        viewer.open().then(() => viewer.setTime(pb.t));
      }
      cursors.set(t, true);
      updateReadout(t);
    },
    hide() {},
    onTime(t, playing, visible) {
      viewer.setTime(t);
      if (!visible) return;
      cursors.set(t, !playing);
      const now = performance.now();
      if (!playing || now - lastReadout > 50) { lastReadout = now; updateReadout(t); }
    },
    onTimeline(tl) {
      for (const j of JOINTS) {
        if (isDrawn(plots[j])) window.Plotly.relayout(plots[j], { shapes: timeShapes(pb.t, tl) });
      }
    },
    destroy() {
      refetch.cancel(); cursors.clear(); zoom.clear(); viewer.close();
      for (const j of JOINTS) purge(plots[j]);
    },
  };
}
