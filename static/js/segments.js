// Segments: the paper's Fig. 4 — 7 segments × (x roll, y pitch, z yaw), the double-stage
// estimate against the recording's reference (the DMP, a vendor filter …, named by its name)
// on one shared, linked time axis.
import { h } from "./dom.js";
import { SEGMENTS, AXES, AXIS_LABEL, MODULE_OF, colourOf, label, sideOf, REFERENCE_COLOUR,
  referenceName } from "./conventions.js";
import { draw, timeLayout, seriesTraces, Cursors, LinkedZoom, purge, isDrawn, timeShapes }
  from "./plots.js";
import { SeriesSource } from "./series.js";
import { segmentIssues, warnMark, isVendor, notApplicable } from "./quality.js";
import { debounce } from "./dom.js";

export function segmentsTab(ctx) {
  const { id, pb, session } = ctx;
  const euler = new SeriesSource(id, "euler");
  const reference = new SeriesSource(id, "reference_euler");
  const refName = referenceName(session.reference);
  const plots = [];
  const note = h("p", { class: "muted small", id: "reference-note" });
  const cells = [h("div", {}), ...AXES.map((a) => h("div", { class: "col-head" }, `${AXIS_LABEL[a]} (deg)`))];
  // modules without a gyroscope: the line is the recorded vendor orientation, not our fusion
  const vendor = new Set(SEGMENTS.filter((seg) => isVendor(session.quality && session.quality[seg])));
  for (const seg of SEGMENTS) {
    const issues = segmentIssues(session.quality && session.quality[seg]);
    cells.push(h("div", { class: `row-head side-${sideOf(seg)}` }, h("strong", {}, label(seg)),
      h("span", { class: "muted" }, ` ${MODULE_OF[seg]} `), warnMark(issues, label(seg)),
      vendor.has(seg) ? h("span", { class: "not-applicable small", "data-segment": seg },
        `algorithm: ${notApplicable(refName)}`) : null));
    for (const axis of AXES) {
      const el = h("div", { class: "euler-plot", "data-segment": seg, "data-axis": axis,
        "aria-label": `${label(seg)} ${AXIS_LABEL[axis]}` });
      plots.push(el);
      cells.push(el);
    }
  }
  const allVendor = vendor.size === SEGMENTS.length;
  const el = h("div", { class: "tab-panel segments" },
    h("p", { class: "line-key" }, h("span", { class: "key solid" }), allVendor
      ? `${refName || "vendor's filter"} as recorded (no gyroscope: no fusion) `
      : "algorithm (double-stage fusion) ",
    allVendor ? null : [h("span", { class: "key dash ref" }), h("span", { id: "reference-key" },
      refName ? `${refName} (reference) ` : "no reference in this recording ")],
    h("span", { class: "key still" }), "still period", note),
    h("div", { class: "euler-grid" }, cells));

  const cursors = new Cursors();
  let range = null;
  let drawn = false;

  async function load(r) {
    const [a, b] = await Promise.allSettled([euler.load(r), reference.load(r)]);
    if (a.status === "rejected") throw a.reason;
    if (b.status === "rejected") {
      note.textContent = ` — reference not available: ${b.reason.message}`;
    } else if (!Object.keys(b.value.series || {}).length) {
      note.textContent = vendor.size ? ` — ${[...vendor].map(label).join(", ")}: the orientation `
        + `is the ${refName || "vendor's filter"}'s as recorded (no gyroscope): nothing to compare`
        : " — this recording has no reference";
    } else note.textContent = "";
  }

  function render() {
    const est = euler.current();
    const ref = reference.error ? null : reference.current();
    return Promise.all(plots.map((p, i) => {
      const { segment, axis } = p.dataset;
      const traces = [
        ...seriesTraces(ref && ref.series[segment], [axis], { colour: REFERENCE_COLOUR,
          dashes: ["dash"], names: [refName || "reference"], width: 1.5 }),
        ...seriesTraces(est && est.series[segment], [axis], { colour: colourOf(segment),
          names: [vendor.has(segment) ? `${refName || "vendor"} as recorded` : "algorithm"],
          width: 1.8 }),
      ];
      const bottom = i >= plots.length - 3;
      return draw(p, traces, timeLayout({ t: pb.t, timeline: ctx.timeline, range, height: 140,
        xTitle: bottom ? "time (s)" : "" }));
    }));
  }

  const refetch = debounce(async (r) => {
    try { await load(r); } catch (e) { console.warn("euler window", e); return; }
    if (range === r) render();
  }, 250);
  const zoom = new LinkedZoom((r) => { range = r; refetch(r); });

  return {
    el,
    async show(t) {
      if (!drawn) {
        drawn = true;
        try { await load(null); } catch (e) {
          el.append(h("p", { class: "error-text" }, `Euler angles not available: ${e.message}`));
        }
        await render();
        for (const p of plots) if (isDrawn(p)) { zoom.add(p); cursors.add(p); }
      }
      cursors.set(t, true);
    },
    hide() {},
    onTime(t, playing, visible) { if (visible) cursors.set(t, !playing); },
    onTimeline(tl) {
      for (const p of plots) if (isDrawn(p)) window.Plotly.relayout(p, { shapes: timeShapes(pb.t, tl) });
    },
    destroy() { refetch.cancel(); cursors.clear(); zoom.clear(); plots.forEach(purge); },
  };
}
