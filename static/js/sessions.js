// The sessions page: find a session (search, subject, state, date range) and upload a new
// recording with one progress bar that covers both the bytes and the server's analysis.
import { getJSON, postJSON, query, TERMINAL_STATES, jobFraction } from "./api.js";
import { current } from "./principal.js";
import { h, clear, debounce, formatDate } from "./dom.js";
import { mountUpload } from "./upload.js";

const STATES = ["", "ready", "analysing", "recording", "finalising", "failed", "interrupted"];

export function mountSessions(root) {
  const filters = {
    q: h("input", { type: "search", id: "filter-q", placeholder: "File name or notes",
      "aria-label": "Search file name or notes" }),
    subject: h("select", { id: "filter-subject", "aria-label": "Subject" },
      h("option", { value: "" }, "All subjects")),
    state: h("select", { id: "filter-state", "aria-label": "State" },
      STATES.map((s) => h("option", { value: s }, s || "Any state"))),
    since: h("input", { type: "date", id: "filter-since", "aria-label": "Recorded from" }),
    until: h("input", { type: "date", id: "filter-until", "aria-label": "Recorded until" }),
  };
  const tbody = h("tbody");
  const status = h("p", { class: "muted", id: "sessions-status", "aria-live": "polite" });
  const table = h("table", { id: "session-table", class: "data-table clickable" },
    h("thead", {}, h("tr", {}, ["Recorded", "Subject", "Source file", "Format", "State"]
      .map((c) => h("th", { scope: "col" }, c)))), tbody);

  const uploadBox = h("section", { class: "card upload-card", "aria-label": "Upload" });
  root.append(h("div", { class: "page sessions-page" },
    h("section", { class: "card list-card" },
      h("h1", {}, "Sessions"),
      h("div", { class: "filters" },
        h("label", {}, "Search ", filters.q), h("label", {}, "Subject ", filters.subject),
        h("label", {}, "State ", filters.state),
        h("span", { class: "date-range" }, h("label", {}, "From ", filters.since),
          h("label", {}, "Until ", filters.until))),
      h("div", { class: "table-scroll" }, table), status),
    uploadBox));

  let alive = true;
  let timer = 0;
  const stopUpload = mountUpload(uploadBox, () => refresh());

  async function loadSubjects() {
    try {
      const subjects = await getJSON("/api/subjects");
      for (const s of subjects) filters.subject.append(h("option", { value: s.code }, s.code));
    } catch (e) { console.warn("subjects", e); }
  }

  async function refresh() {
    clearTimeout(timer);
    const until = filters.until.value ? nextDay(filters.until.value) : "";  // inclusive day
    const url = `/api/sessions${query({ q: filters.q.value.trim(), subject: filters.subject.value,
      state: filters.state.value, since: filters.since.value, until })}`;
    try {
      const sessions = await getJSON(url);
      if (!alive) return;
      render(sessions);
      // keep polling while anything is still being analysed or recorded
      if (sessions.some((s) => !TERMINAL_STATES.has(s.state))) timer = setTimeout(refresh, 2000);
    } catch (e) {
      if (alive) status.textContent = `Could not load sessions: ${e.message}`;
    }
  }

  function render(sessions) {
    clear(tbody);
    for (const s of sessions) {
      const open = () => { location.hash = `#/session/${s.id}`; };
      tbody.append(h("tr", { tabindex: 0, "data-session": s.id, onclick: open,
        onkeydown: (ev) => { if (ev.key === "Enter") open(); } },
      h("td", {}, formatDate(s.recorded_at)), h("td", {}, s.subject_code || "—"),
      h("td", { class: "file" }, s.source_filename || "—"), h("td", {}, s.source_format),
      h("td", {}, stateCell(s), recordingControls(s))));
    }
    status.textContent = sessions.length ? `${sessions.length} session(s). Click a row to open.`
      : "No sessions match.";
  }

  // a recording runs on the server whatever became of the page that started it (closed,
  // another computer): the list says so, and its owner can stop it from here
  function recordingControls(s) {
    if (s.state !== "recording") return null;
    const me = current();
    const live = h("a", { href: "#/live", class: "small", onclick: (ev) => ev.stopPropagation() }, "live view");
    if (!me || me.id !== s.owner) return [" ", live];
    const stop = h("button", { class: "button danger small stop-recording", type: "button",
      "data-session": s.id, title: "stop this recording: it is saved and analysed" }, "■ Stop");
    stop.addEventListener("click", async (ev) => {
      ev.stopPropagation();
      stop.disabled = true;
      try {
        await postJSON("/api/live/stop", { session_id: s.id });
        status.textContent = "Recording stopped: it is being analysed.";
      } catch (e) {
        status.textContent = `Could not stop the recording: ${e.message}`;
      }
      refresh();
    });
    return [" ", stop, " ", live];
  }

  const refreshSoon = debounce(refresh, 300);
  filters.q.addEventListener("input", refreshSoon);
  for (const k of ["subject", "state", "since", "until"]) {
    filters[k].addEventListener("change", refresh);
  }
  loadSubjects();
  refresh();
  return () => { alive = false; clearTimeout(timer); refreshSoon.cancel(); stopUpload(); };
}

/** What the analysis could not compute, in words ("no joint angles"), and why; null when
 * nothing was withheld. */
export function withheldOf(s) {
  const w = s && s.state === "ready" && s.withheld;
  const keys = w ? Object.keys(w) : [];
  if (!keys.length) return null;
  // the reasons name what they lack ("no pelvis module: the body frame … need it")
  return { what: keys.map((k) => `no ${k.replace(/_/g, " ")}`).join(", "),
    why: keys.map((k) => w[k]).join("; ") };
}

/** The state badge: "ready" is green only when everything was computed. */
export function stateBadge(s, attrs = {}) {
  const w = withheldOf(s);
  if (!w) return h("span", { class: `badge state-${s.state}`, ...attrs }, s.state);
  return h("span", { class: "badge state-withheld", title: w.why, "aria-label": `ready, ${w.what}: ${w.why}`,
    ...attrs }, `ready · ${w.what}`);
}

export function stateCell(s) {
  const badge = stateBadge(s);
  if (TERMINAL_STATES.has(s.state) || !s.job) {
    return s.error ? [badge, " ", h("span", { class: "error-text" }, s.error)] : badge;
  }
  const pct = Math.round(100 * jobFraction(s.job));
  return [badge, " ", h("span", { class: "muted" }, `${s.job.stage} ${pct} %`)];
}

function nextDay(date) {
  const d = new Date(`${date}T00:00:00Z`);
  d.setUTCDate(d.getUTCDate() + 1);
  return d.toISOString().slice(0, 10);
}
