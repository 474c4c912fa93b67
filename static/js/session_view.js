// The session view: header (who, when, which file, quality, notes), tabs chosen for the
// clinician's usual questions, and the playback bar that drives every tab's cursor.
import { getJSON, postJSON, jobFraction, TERMINAL_STATES } from "./api.js";
import { h, clear, formatDate } from "./dom.js";
import { qualitySummary } from "./quality.js";
import { legend } from "./legend.js";
import { Playback, playbackBar } from "./playback.js";
import { SeriesSource } from "./series.js";
import { overviewTab } from "./overview.js";
import { segmentsTab } from "./segments.js";
import { agreementTab } from "./agreement.js";
import { exportTab } from "./export_tab.js";

const TABS = [
  ["overview", "Overview", "3D view and joint angles"],
  ["segments", "Segments", "21 Euler angles vs reference"],
  ["agreement", "Agreement", "Bland–Altman and RMSE"],
  ["export", "Export", "downloads"],
];

export function mountSessionView(root, id, tabName = "overview") {
  let alive = true;
  let timer = 0;
  let cleanup = [];
  const box = h("div", { class: "session-view" }, h("p", { class: "pad muted" }, "Loading session…"));
  root.append(box);

  async function load() {
    let s;
    try { s = await getJSON(`/api/sessions/${id}`); } catch (e) {
      clear(box).append(h("p", { class: "pad error-text" }, `Cannot open session: ${e.message}`),
        h("p", { class: "pad" }, h("a", { href: "#/" }, "Back to sessions")));
      return;
    }
    if (!alive) return;
    if (s.state !== "ready") {
      clear(box).append(header(s), h("p", { class: "pad", id: "session-wait", role: "status" },
        TERMINAL_STATES.has(s.state) ? `This session is ${s.state}: ${s.error || "no analysis"}.`
          : `Analysing — ${s.job ? s.job.stage : s.state} ${Math.round(100 * jobFraction(s.job))} %`));
      if (!TERMINAL_STATES.has(s.state)) timer = setTimeout(load, 1000);
      return;
    }
    await build(s);
  }

  async function build(s) {
    const joints = new SeriesSource(id, "joints");
    let full = null;
    try { full = await joints.loadFull(); } catch (e) { console.warn("joints", e); }
    if (!alive) return;
    const tr = (full && full.t_range) || [0, 1];
    const timeline = { t0: tr[0], t1: tr[1], still_periods: [], events: [], ...(s.timeline || {}) };
    const dt = full && full.n_samples > 1 ? (tr[1] - tr[0]) / (full.n_samples - 1) : 0.01;
    const pb = new Playback(timeline.t0, timeline.t1, Math.max(0.01, dt));
    const ctx = { id, session: s, timeline, pb, joints };

    const tabs = {
      overview: overviewTab(ctx), segments: segmentsTab(ctx),
      agreement: agreementTab(ctx), export: exportTab(ctx),
    };
    const bar = playbackBar(pb, { onMarker: async (lbl, t) => {
      const res = await postJSON(`/api/sessions/${id}/markers`, { t_s: t, label: lbl });
      timeline.events = (res && res.events) || [...timeline.events, { t_s: t, label: lbl }];
      bar.setTimeline(timeline);
      for (const tab of Object.values(tabs)) tab.onTimeline(timeline);
    } });
    bar.setTimeline(timeline);

    let active = null;
    const buttons = TABS.map(([key, text, hint]) => h("button", { class: "tab", type: "button",
      role: "tab", "data-tab": key, id: `tab-${key}`, "aria-controls": `panel-${key}`,
      title: hint, onclick: () => show(key) }, text));
    function show(key) {
      if (!tabs[key]) key = "overview";
      if (active === key) return;
      if (active) tabs[active].hide();
      active = key;
      for (const b of buttons) {
        const on = b.dataset.tab === key;
        b.classList.toggle("active", on);
        b.setAttribute("aria-selected", String(on));
      }
      for (const [k, tab] of Object.entries(tabs)) tab.el.hidden = k !== key;
      tabs[key].show(pb.t);
      // the tab is part of the address (shareable with a remote physiotherapist)
      history.replaceState(null, "", `#/session/${id}/${key}`);
    }

    const unsub = pb.subscribe((t, playing) => {
      for (const tab of Object.values(tabs)) tab.onTime(t, playing, tab === tabs[active]);
    });
    clear(box).append(header(s),
      h("nav", { class: "tabs", "aria-label": "Session views" },
        h("div", { role: "tablist", class: "tablist" }, buttons), legend()),
      h("div", { class: "tab-panels" }, Object.entries(tabs).map(([k, tab]) => {
        tab.el.id = `panel-${k}`; tab.el.setAttribute("role", "tabpanel"); tab.el.hidden = true;
        return tab.el;
      })),
      bar.el);
    show(tabName);
    cleanup = [unsub, () => bar.destroy(), () => pb.destroy(),
      ...Object.values(tabs).map((t) => () => t.destroy())];
  }

  load();
  return () => {
    alive = false;
    clearTimeout(timer);
    for (const fn of cleanup) { try { fn(); } catch (e) { console.warn(e); } }
  };
}

function header(s) {
  const missing = ["M1", "M2", "M3", "M4", "M5", "M6", "M7"]
    .filter((m) => s.calibrated_modules && !s.calibrated_modules.includes(m));
  const notes = (s.notes_analysis || []).map((n) => (typeof n === "string" ? n : JSON.stringify(n)));
  return h("section", { class: "session-header", "aria-label": "Session" },
    h("div", { class: "session-title" },
      h("h1", {}, s.subject_code || "No subject", h("span", { class: "muted" },
        ` · ${formatDate(s.recorded_at)}`)),
      h("div", { class: "session-meta" },
        h("span", { title: "source file" }, `file: ${s.source_filename || "—"}`),
        h("span", {}, `format: ${s.source_format}`), h("span", {}, `protocol: ${s.protocol}`),
        h("span", { class: `badge state-${s.state}` }, s.state))),
    h("div", { class: "session-quality", id: "quality-summary" }, qualitySummary(s.quality),
      s.calibrated_modules ? h("span", { class: missing.length ? "flag bad" : "flag ok",
        title: missing.length ? `${missing.join(", ")}: no magnetometer calibration was used`
          : "every module had a calibration" },
      missing.length ? `⚠ uncalibrated: ${missing.join(", ")}` : "✓ calibrated: M1–M7") : null),
    notes.length || s.notes ? h("ul", { class: "analysis-notes", id: "analysis-notes" },
      s.notes ? h("li", { class: "muted" }, s.notes) : null,
      notes.map((n) => h("li", {}, n))) : null);
}
