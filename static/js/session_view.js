// The session view: header (who, when, which file, quality, notes), tabs chosen for the
// clinician's usual questions, and the playback bar that drives every tab's cursor.
import { getJSON, postJSON, jobFraction, TERMINAL_STATES } from "./api.js";
import { h, clear, formatDate } from "./dom.js";
import { qualitySummary } from "./quality.js";
import { rangeSummary } from "./physiology.js";
import { legend } from "./legend.js";
import { Playback, playbackBar } from "./playback.js";
import { SeriesSource } from "./series.js";
import { overviewTab } from "./overview.js";
import { segmentsTab } from "./segments.js";
import { agreementTab } from "./agreement.js";
import { exportTab } from "./export_tab.js";
import { shareTab } from "./share.js";
import { mountLive } from "./live.js";
import { current } from "./principal.js";
import { importPanel } from "./import_panel.js";
import { stateBadge, withheldOf } from "./sessions.js";
import { referenceName } from "./conventions.js";

// [key, text, hint, who sees it]: a reviewer exports nothing; only the owner shares
const TABS = [
  ["overview", "Overview", "3D view and joint angles", () => true],
  ["segments", "Segments", "21 Euler angles vs reference", () => true],
  ["agreement", "Agreement", "Bland–Altman and RMSE", () => true],
  ["export", "Export", "downloads", (r) => !r.reviewer],
  ["share", "Share", "review links and colleagues", (r) => r.owner],
];
const MAKERS = { overview: overviewTab, segments: segmentsTab, agreement: agreementTab,
  export: exportTab, share: shareTab };

/** What the signed-in principal may do with session `s`. */
function rightsOn(s) {
  const me = current() || {};
  const reviewer = me.role === "reviewer";
  return { reviewer, owner: !reviewer && Boolean(me.id) && s.owner === me.id };
}

export function mountSessionView(root, id, tabName = "overview") {
  let alive = true;
  let timer = 0;
  let cleanup = [];
  const box = h("div", { class: "session-view" }, h("p", { class: "pad muted" }, "Loading session…"));
  root.append(box);

  // a changed mapping re-analyses this session: start over from its detail
  function reload() {
    for (const fn of cleanup) { try { fn(); } catch (e) { console.warn(e); } }
    cleanup = [];
    clearTimeout(timer);
    clear(box).append(h("p", { class: "pad muted" }, "Mapping changed: analysing again…"));
    load();
  }
  const actions = { onRemapped: reload };

  async function load() {
    let s;
    try { s = await getJSON(`/api/sessions/${id}`); } catch (e) {
      if (!alive) return;
      clear(box).append(h("p", { class: "pad error-text" }, `Cannot open session: ${e.message}`),
        rightsOn({}).reviewer ? null : h("p", { class: "pad" }, h("a", { href: "#/" }, "Back to sessions")));
      return;
    }
    if (!alive) return;
    if (s.state === "recording" && await watchLive(s)) return;
    if (s.state !== "ready") {
      clear(box).append(header(s, rightsOn(s), actions), h("p", { class: "pad", id: "session-wait", role: "status" },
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
    const timeline = { t0: tr[0], t1: tr[1], still_periods: [], gaps: [], events: [], ...(s.timeline || {}) };
    const dt = full && full.n_samples > 1 ? (tr[1] - tr[0]) / (full.n_samples - 1) : 0.01;
    const pb = new Playback(timeline.t0, timeline.t1, Math.max(0.01, dt));
    const ctx = { id, session: s, timeline, pb, joints };

    const rights = rightsOn(s);
    const shown = TABS.filter(([, , , may]) => may(rights));
    const tabs = Object.fromEntries(shown.map(([key]) => [key, MAKERS[key](ctx)]));
    // a reviewer only looks: no markers (the server refuses them too)
    const markersChanged = (events) => {
      timeline.events = events;
      bar.setTimeline(timeline);
      for (const tab of Object.values(tabs)) tab.onTimeline(timeline);
    };
    const bar = playbackBar(pb, rights.reviewer ? { onMarker: null } : {
      onMarker: async (lbl, t) => {
        const res = await postJSON(`/api/sessions/${id}/markers`, { t_s: t, label: lbl });
        markersChanged((res && res.events) || [...timeline.events, { t_s: t, label: lbl }]);
      },
      onDeleteMarker: async (ev) => {
        const res = await getJSON(`/api/sessions/${id}/markers/${encodeURIComponent(ev.id)}`,
          { method: "DELETE" });
        markersChanged((res && res.events) || timeline.events.filter((e) => e.id !== ev.id));
      } });
    bar.setTimeline(timeline);

    let active = null;
    const buttons = shown.map(([key, text, hint]) => h("button", { class: "tab", type: "button",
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
    clear(box).append(header(s, rights, actions),
      h("nav", { class: "tabs", "aria-label": "Session views" },
        h("div", { role: "tablist", class: "tablist" }, buttons), legend(s.reference)),
      h("div", { class: "tab-panels" }, Object.entries(tabs).map(([k, tab]) => {
        tab.el.id = `panel-${k}`; tab.el.setAttribute("role", "tabpanel"); tab.el.hidden = true;
        return tab.el;
      })),
      bar.el);
    show(tabName);
    cleanup = [unsub, () => bar.destroy(), () => pb.destroy(),
      ...Object.values(tabs).map((t) => () => t.destroy())];
  }

  // a running live capture: its live view, read-only here (the Live page operates the suit);
  // when the capture stops, the recorded session is analysed and shown as usual
  async function watchLive(s) {
    let st;
    try { st = await getJSON("/api/live/status"); } catch { return false; }
    if (!alive || !st.active || st.session_id !== id) return false;
    clear(box).append(header(s, rightsOn(s), actions));
    const area = h("div", { class: "session-live" });
    box.append(area);
    const stop = mountLive(area, { watch: id, operable: rightsOn(s).owner, onEnd: () => {
      if (!alive) return;
      cleanup = cleanup.filter((fn) => fn !== stop);
      stop();
      clear(box).append(h("p", { class: "pad muted" }, "The recording has stopped: loading it…"));
      timer = setTimeout(load, 1000);
    } });
    cleanup.push(stop);
    return true;
  }

  load();
  return () => {
    alive = false;
    clearTimeout(timer);
    for (const fn of cleanup) { try { fn(); } catch (e) { console.warn(e); } }
  };
}

function header(s, rights, actions = {}) {
  const missing = ["M1", "M2", "M3", "M4", "M5", "M6", "M7"]
    .filter((m) => s.calibrated_modules && !s.calibrated_modules.includes(m));
  const withheld = withheldOf(s);
  const reasons = new Set(Object.values(s.withheld || {}));
  const notes = (s.notes_analysis || []).map((n) => (typeof n === "string" ? n : JSON.stringify(n)))
    .filter((n) => !reasons.has(n));  // the withheld reasons have their own line
  const ref = s.state === "ready" ? h("span", { id: "reference-name", title: "what the agreement "
    + "and the amber dashed lines compare with" }, s.reference
    ? `reference: ${referenceName(s.reference)}` : "reference: none in this recording") : null;
  return h("section", { class: "session-header", "aria-label": "Session" },
    h("div", { class: "session-title" },
      h("h1", {}, s.subject_code || "No subject", h("span", { class: "muted" },
        ` · ${formatDate(s.recorded_at)}`)),
      h("div", { class: "session-meta" },
        h("span", { title: "source file" }, `file: ${s.source_filename || "—"}`),
        h("span", {}, `format: ${s.source_format}`), h("span", {}, `protocol: ${s.protocol}`),
        ref, stateBadge(s, { id: "session-state" }),
        !rights.reviewer && !rights.owner ? h("span", { class: "badge shared", id: "shared-badge",
          title: "a colleague shared this subject's sessions with you" },
          s.owner_name ? `shared with you by ${s.owner_name}` : "shared with you") : null)),
    h("div", { class: "session-quality", id: "quality-summary" }, qualitySummary(s.quality),
      s.quality ? rangeSummary(s.range_flags) : null,
      s.calibrated_modules ? h("span", { class: missing.length ? "flag bad" : "flag ok",
        title: missing.length ? `${missing.join(", ")}: no magnetometer calibration was used`
          : "every module had a calibration" },
      missing.length ? `⚠ uncalibrated: ${missing.join(", ")}` : "✓ calibrated: M1–M7") : null),
    withheld ? h("p", { class: "notice withheld-note", id: "withheld-note", role: "note" },
      h("strong", {}, `Ready, but ${withheld.what}: `), withheld.why) : null,
    s.notes ? h("p", { class: "session-notes muted", id: "session-notes" }, s.notes) : null,
    h("div", { class: "header-details" }, notesPanel(notes),
      importPanel(s, { owner: rights.owner, onRemapped: actions.onRemapped })));
}

/** The analysis' notes (`notes_analysis`: replaced headings, modules aligned on their own
 *  still window, gaps …), collapsed beside "Imported": the flags above say the gist. */
function notesPanel(notes) {
  if (!notes.length) return null;
  return h("details", { class: "analysis-details", id: "analysis-details" },
    h("summary", {}, `Analysis notes (${notes.length})`),
    h("ul", { class: "analysis-notes", id: "analysis-notes" }, notes.map((n) => h("li", {}, n))));
}
