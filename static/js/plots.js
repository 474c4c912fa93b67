// Plotly helpers shared by every plot: one look (fonts ≥ 12 px, minimal modebar), SVG
// `scatter` only (27 WebGL contexts would exhaust the browser), a cursor line over every time
// plot, still periods and events as shapes, linked zoom across a group of plots.

import { splitOutside, outsideTrace } from "./physiology.js";

const Plotly = () => window.Plotly;

export const PLOT_CONFIG = {
  displaylogo: false, responsive: true, displayModeBar: "hover", scrollZoom: false,
  modeBarButtons: [["zoom2d", "pan2d", "resetScale2d", "toImage"]], doubleClick: "reset",
};

export const FONT = { family: "system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif",
  size: 12, color: "#1a202c" };

/** Shapes of a time plot: still periods, gaps in time (no data; the filter started afresh
 *  after each) and events. The cursor is not a shape: moving a
 *  shape is a Plotly relayout (a redraw of the whole plot), far too slow for 21 plots at 60
 *  Hz; it is a DOM line over the plot area (see `Cursors`). `t` is kept for callers. */
export function timeShapes(t, timeline) {
  const shapes = [];
  for (const [a, b] of (timeline && timeline.still_periods) || []) {
    shapes.push({ type: "rect", xref: "x", yref: "paper", x0: a, x1: b, y0: 0, y1: 1,
      fillcolor: "rgba(113, 128, 150, 0.16)", line: { width: 0 }, layer: "below" });
  }
  for (const [a, b] of (timeline && timeline.gaps) || []) {
    shapes.push({ type: "rect", xref: "x", yref: "paper", x0: a, x1: b, y0: 0, y1: 1,
      fillcolor: "rgba(197, 48, 48, 0.14)", line: { width: 1, color: "rgba(197, 48, 48, 0.6)",
        dash: "dot" }, layer: "below", name: "gap" });
  }
  for (const ev of (timeline && timeline.events) || []) {
    if (!Number.isFinite(ev.t_s)) continue;  // a marker without a time is only listed
    shapes.push({ type: "line", xref: "x", yref: "paper", x0: ev.t_s, x1: ev.t_s, y0: 0, y1: 1,
      line: { color: "#805ad5", width: 1, dash: "dot" }, layer: "below" });
  }
  return shapes;
}

/** `yRange`: a fixed y axis ([low, high]; joint plots: around what is drawn, never
 *  stretched by an impossible value); autorange without. */
export function timeLayout({ t = 0, timeline = null, range = null, yTitle = "deg",
  xTitle = "", height, margin = {}, yRange = null } = {}) {
  // no height: Plotly fills the container, whose size the CSS grid decides
  return {
    ...(height ? { height } : {}), autosize: true, font: FONT, showlegend: false, hovermode: "x",
    margin: { l: 46, r: 8, t: 6, b: xTitle ? 34 : 22, ...margin },
    paper_bgcolor: "#ffffff", plot_bgcolor: "#ffffff", dragmode: "zoom",
    xaxis: { title: xTitle ? { text: xTitle, standoff: 4 } : undefined, zeroline: false,
      gridcolor: "#edf2f7", linecolor: "#a0aec0", ticks: "outside", ticklen: 3,
      ...(range ? { range: range.slice(), autorange: false } : { autorange: true }) },
    // y is fixed: a drag zooms time only, so all linked plots stay comparable
    yaxis: { title: { text: yTitle, standoff: 2 }, fixedrange: true, zeroline: true,
      zerolinecolor: "#cbd5e0", gridcolor: "#edf2f7", linecolor: "#a0aec0",
      ...(yRange ? { range: yRange.slice(), autorange: false } : {}) },
    shapes: timeShapes(t, timeline),
  };
}

/** Traces of one series' columns; nulls stay gaps (a dropped stretch is not drawn over).
 *  `limits(column)` → [low, high] (joint angles): a sample outside is cut out of the line and
 *  drawn as a × at the edge instead (physiology.js), after all the lines. */
export function seriesTraces(series, columns, { colour, dashes, names, width = 1.6,
  opacity = 1, group = "", limits = null } = {}) {
  if (!series) return [];
  const marks = [];
  const lines = columns.map((c, i) => {
    const name = names ? names[i] : c;
    const lim = limits ? limits(c) : null;
    const { y, out } = splitOutside(series.time_s, series.values[c] || [], lim);
    const mark = outsideTrace(out, lim, name);
    if (mark) marks.push(mark);
    return {
      type: "scatter", mode: "lines", x: series.time_s, y,
      name, legendgroup: group, meta: { column: c, range: lim },
      line: { color: colour, width: Array.isArray(width) ? width[i] : width,
        dash: dashes ? dashes[i] : "solid" },
      opacity, connectgaps: false, hovertemplate: "%{y:.1f}°",
    };
  });
  return [...lines, ...marks];
}

export function countPoints(traces) {
  let n = 0;
  for (const tr of traces) for (const y of tr.y || []) if (y !== null && y !== undefined) n += 1;
  return n;
}

/** Draw (first time) or update (Plotly.react) and record how many points are on screen. */
export async function draw(el, traces, layout, config = PLOT_CONFIG) {
  if (!Plotly()) { el.textContent = "Plotting library not loaded."; return; }
  await Plotly().react(el, traces, layout, config);
  el.dataset.points = String(countPoints(traces));
}

export function isDrawn(el) { return Boolean(el && el._fullLayout && el.data); }

export function purge(el) { if (isDrawn(el) && Plotly()) Plotly().purge(el); }

/** The cursor on many plots: one absolutely placed line per plot, moved with a CSS
 *  transform from the plot's own x axis (data → pixels) once per animation frame, however
 *  many times the scrubber fires. Off-screen plots catch up when they scroll into view;
 *  a zoom or resize re-places the line (plotly_afterplot). */
export class Cursors {
  constructor() {
    this.els = new Set();
    this.visible = new Set();
    this.t = 0;
    this.frame = 0;
    this.observer = new IntersectionObserver((entries) => {
      for (const e of entries) {
        if (e.isIntersecting) { this.visible.add(e.target); this._move(e.target); }
        else this.visible.delete(e.target);
      }
    });
  }
  add(el) {
    if (this.els.has(el)) return;
    this.els.add(el);
    this.observer.observe(el);
    if (el.on) el.on("plotly_afterplot", () => this._move(el));
    this._move(el);
  }
  clear() {
    this.observer.disconnect(); this.els.clear(); this.visible.clear();
    cancelAnimationFrame(this.frame); this.frame = 0;
  }
  /** `exact`: also the plots off screen (on pause); either way at most once per frame. */
  set(t, exact) {
    this.t = t;
    this.exact = this.exact || exact;
    if (this.frame) return;
    this.frame = requestAnimationFrame(() => {
      this.frame = 0;
      const all = this.exact;
      this.exact = false;
      for (const el of all ? this.els : this.visible) this._move(el);
    });
  }
  _move(el) {
    const fl = el._fullLayout;
    const xa = fl && fl.xaxis;
    if (!xa || !xa.l2p || !fl._size) return;
    let line = el.querySelector(":scope > .plot-cursor");
    if (!line) {
      line = document.createElement("div");
      line.className = "plot-cursor";
      line.setAttribute("aria-hidden", "true");
      if (getComputedStyle(el).position === "static") el.style.position = "relative";
      el.append(line);
    }
    const x = xa.l2p(this.t);
    const inside = Number.isFinite(x) && x >= 0 && x <= xa._length;
    line.style.display = inside ? "" : "none";
    line.style.top = `${fl._size.t}px`;
    line.style.height = `${fl._size.h}px`;
    line.style.transform = `translateX(${fl._size.l + x}px)`;
    line.dataset.t = String(this.t);
  }
}

/** Linked zoom and pan: a change of the time range on one plot is applied to the others.
 *  Feedback loops are cut twice: while applying, events are ignored, and a range equal to
 *  the group's current one is never re-applied. */
export class LinkedZoom {
  constructor(onRange) { this.els = []; this.range = null; this.syncing = false;
    this.onRange = onRange; }
  add(el) {
    this.els.push(el);
    el.on("plotly_relayout", (ev) => this._changed(el, ev));
  }
  clear() { this.els = []; }
  _changed(src, ev) {
    let r;
    if (ev["xaxis.autorange"]) r = null;
    else if ("xaxis.range[0]" in ev) r = [ev["xaxis.range[0]"], ev["xaxis.range[1]"]];
    else if (Array.isArray(ev["xaxis.range"])) r = ev["xaxis.range"].slice();
    else return;  // a cursor move, y axis, …: not a time-range change
    if (this.syncing || sameRange(r, this.range)) return;
    this.range = r;
    this.syncing = true;
    const update = r ? { "xaxis.range": r.slice(), "xaxis.autorange": false }
      : { "xaxis.autorange": true };
    const others = this.els.filter((e) => e !== src && isDrawn(e));
    Promise.all(others.map((e) => Plotly().relayout(e, update)))
      .finally(() => { this.syncing = false; });
    this.onRange(r);
  }
}

function sameRange(a, b) {
  if (a === null || b === null) return a === b;
  return Math.abs(a[0] - b[0]) < 1e-9 && Math.abs(a[1] - b[1]) < 1e-9;
}

/** Nearest sample of a series at time t (binary search on its own time axis). */
export function valueAt(series, column, t) {
  if (!series || !series.time_s.length) return null;
  const ts = series.time_s;
  let lo = 0;
  let hi = ts.length - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (ts[mid] <= t) lo = mid; else hi = mid;
  }
  const i = Math.abs(ts[hi] - t) < Math.abs(ts[lo] - t) ? hi : lo;
  const v = series.values[column] && series.values[column][i];
  return v === undefined ? null : v;
}
