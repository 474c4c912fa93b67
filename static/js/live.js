// The live view, its workflow in order: connect the suit → the pre-recording check →
// calibration where needed → record → stop (live_steps.js shows where it stands). Link health
// always in sight (the truth: "not connected" shows no stale rates), the 3D model that follows
// the patient while recording, the last 10 s of the six joints (time from the recording's
// start), markers. `watch` (a session id): the same picture read-only — no suit controls, no
// check — for a colleague or a review link looking on; `onEnd()` when that capture is over.
import { getJSON, postJSON } from "./api.js";
import { closedForAuth } from "./principal.js";
import { h } from "./dom.js";
import { JOINTS, COLUMN_LABEL, COLUMN_DASH, HINGE_COLOUR, MODULE_OF, colourOf, columnsOf, label, jointTitle } from "./conventions.js";
import { draw, timeLayout, purge, isDrawn } from "./plots.js";
import { Viewer } from "./viewer.js";
import { renderCheck, calibrationOffer, modulesToCalibrate } from "./live_check.js";
import { calibrationPanel } from "./calibration.js";
import { liveSteps } from "./live_steps.js";

const DISPLAY_HZ = 20;
const WINDOW_S = 10;
const MAX_POINTS = WINDOW_S * DISPLAY_HZ + 10;
const LINK_TIMEOUT_MS = 1000;

export function mountLive(root, { watch = null, onEnd = () => {}, operable = false } = {}) {
  let alive = true;
  let connected = false;  // the suit's link is open (this page's owner's, or the watched one)
  let recording = false;  // … and a session is being recorded
  let lastCheck = null;  // the newest pre-recording check (null: none yet since connecting)
  let savedId = null;  // the session the last Stop saved
  let sessionId = null;
  let calibrated = null;
  let ws = null;
  let lastMsg = 0;  // when the last new frame arrived
  let lastFrames = -1;
  let lastLink = null;
  let magDisturbed = [];  // segments whose heading the gyro holds (the extended form's rejection)
  let gyroSaturated = [];  // segments whose gyro clipped at its range in the last seconds
  let gyroRange = null;
  let lastTick = -1;
  let buffer = [];
  let viewer = null;
  let pollTimer = 0;
  let generation = 0;  // bumped by start/stop: a poll begun before them is stale
  let socketTimer = 0;
  let withheld = false;  // another clinician's capture runs: nothing of it is shown here

  const link = h("div", { id: "live-link", class: "link-bar", role: "region", "aria-label": "Link health" });
  // the check body is rebuilt every second; the calibration panel and its offer are not,
  // so a button is never replaced under the operator's pointer
  const checkBody = h("div", { class: "check-body" }, h("p", { class: "muted" }, "Checking…"));
  let need = [];
  const calPanel = calibrationPanel({ onChange: (state) => {
    offer.update(need, calPanel.busy());
    if (state === "done") refreshCheck();  // the new record changes the module's state now
  } });
  const offer = calibrationOffer((code) => {
    if (calPanel.busy()) return;
    check.scrollTop = 0;
    calPanel.start(code);
  });
  const check = h("section", { id: "live-check", class: "card check-card" }, calPanel.el, checkBody, offer.el);
  const subject = h("input", { type: "text", id: "live-subject", placeholder: "subject code", size: 12 });
  const portSelect = h("select", { id: "live-port", "aria-label": "Serial port" });
  const portLabel = h("label", { hidden: true }, "Port ", portSelect);
  const connect = h("button", { id: "live-connect", class: "button primary", type: "button" }, "Connect");
  const disconnect = h("button", { id: "live-disconnect", class: "button", type: "button", hidden: true }, "Disconnect");
  const record = h("button", { id: "live-record", class: "button primary", type: "button", disabled: true,
    title: "enabled when the pre-recording check has passed" }, "● Record");
  const recordAnyway = h("button", { id: "live-record-anyway", class: "button", type: "button", hidden: true,
    title: "record although the pre-recording check has not passed (it says why)" }, "Record anyway");
  const stop = h("button", { id: "live-stop", class: "button danger", type: "button", hidden: true }, "■ Stop recording");
  const steps = liveSteps();
  const markLabel = h("input", { type: "text", id: "live-marker-label", value: "event", size: 10, "aria-label": "Marker label" });
  const mark = h("button", { id: "live-marker", class: "button", type: "button", disabled: true }, "+ Marker");
  const msg = h("span", { id: "live-status", role: "status", "aria-live": "polite" });
  const viewerBox = h("div", { class: "viewer-box live-viewer" },
    h("div", { class: "viewer-placeholder" }, "The 3D view opens when the suit is connected."));
  const plots = {};
  const plotGrid = h("div", { class: "live-plots" },
    h("div", { class: "col-head side-left" }, "Left"), h("div", { class: "col-head side-right" }, "Right"),
    ["hip", "knee", "ankle"].flatMap((k) => ["left", "right"].map((side) => {
      const j = `${side}_${k}`;
      plots[j] = h("div", { class: "live-plot", "data-joint": j });
      // the name only: a quarter-width cell has no room for the angles (the key above says them)
      return h("figure", { class: `plot-cell side-${side}` }, h("figcaption", { title: jointTitle(j) },
        h("strong", {}, label(j))), plots[j]);
    })));
  const plotNote = h("p", { class: "muted small", id: "live-plot-note" });
  const lineKey = h("p", { class: "line-key", title: `the last ${WINDOW_S} s, degrees` },
    h("span", { class: "key solid" }), "flexion / dorsiflexion ", h("span", { class: "key dash" }),
    "adduction / inversion ", h("span", { class: "key dot" }), "int. rotation ",
    h("span", { class: "key-pair", title: "green, knees only, from the first seconds of "
      + "walking on: flexion from the thigh's and shank's gyros and accelerometers alone (hinge "
      + "constraint: no magnetometer, and it leans on the accelerometers where a gyro clips); "
      + "adduction and rotation with the shank's heading relative to the thigh from the hinge "
      + "instead of the magnetometer. Where they part from the coloured lines, suspect the "
      + "field or a clipping gyro." },
    h("span", { class: "key hinge" }), "knee from the hinge, no magnetometer"));

  root.append(h("div", { class: `page live-page${watch ? " watching" : ""}` },
    link,
    watch ? h("p", { class: "live-controls muted", id: "live-watching" }, "Live, as it is "
      + "recorded (read-only). The recorded session opens here when the recording stops.",
    operable ? [" ", h("a", { href: "#/live" }, "Stop or mark it on the Live page")] : null)
      : [h("div", { class: "live-controls" }, portLabel, connect, disconnect,
        h("label", {}, "Subject ", subject), record, recordAnyway, stop,
        h("span", { class: "marker-group" }, markLabel, mark), msg), steps.el],
    h("div", { class: "live-grid" }, watch ? null : check,
      h("section", { class: "live-3d" }, viewerBox,
        h("p", { class: "caption" }, "The model follows the patient by itself. Left blue, right red.")),
      h("section", { class: "live-plot-section" }, lineKey, plotNote, plotGrid))));

  // ---- link health: redrawn on every message and by a watchdog, so silence shows as loss
  function renderLink() {
    const silent = performance.now() - lastMsg > LINK_TIMEOUT_MS;
    const l = (connected && lastLink) || {};  // not connected: no stale rates shown as the link's
    const lost = connected && (silent || l.state !== "open");
    link.className = `link-bar ${lost ? "lost" : connected ? "good" : "idle"}`;
    const item = (k, v, idAttr) => h("span", { class: "link-item", id: idAttr }, h("span", { class: "muted" }, `${k} `), v);
    link.replaceChildren(...[
      h("strong", { class: "link-state" }, lost ? "LINK LOST" : connected ? "LINK OK" : "not connected"),
      connected ? h("span", { class: `link-item${recording ? " rec" : ""}`, id: "live-recording" },
        recording ? "● recording" : "not recording") : null,
      item("link", l.state || "—"),
      item("frames/s", Number.isFinite(l.frames_per_s) ? l.frames_per_s.toFixed(1) : "—", "live-frames"),
      item("dropped frames", l.dropped_frames ?? "—"), item("CRC errors", l.crc_errors ?? "—"),
      item("reconnects", l.reconnects ?? "—"),
      connected ? magneticItem() : null,
      connected && gyroSaturated.length ? saturationItem() : null,
      lost && silent && lastMsg ? item("no data for", `${((performance.now() - lastMsg) / 1000).toFixed(1)} s`) : null,
    ].filter(Boolean));
  }

  // a field whose strength or dip is off the reference is not trusted for heading; on a module
  // without a calibration record the cause is more likely its own iron than the room's
  function magneticItem() {
    const uncal = (seg) => Array.isArray(calibrated) && !calibrated.includes(MODULE_OF[seg]);
    const room = magDisturbed.filter((seg) => !uncal(seg));
    const own = magDisturbed.filter(uncal);
    const parts = [];
    if (room.length) parts.push(`disturbed: ${room.map(label).join(", ")} (heading from the gyro)`);
    if (own.length) parts.push(`inconsistent, not calibrated: ${own.map(label).join(", ")}`);
    return h("span", { class: `link-item${parts.length ? " mag-warn" : ""}`, id: "live-magnetic",
      title: "a field whose strength or dip is off the reference is not trusted for heading: "
        + "the gyro holds the heading meanwhile" },
    h("span", { class: "muted" }, "magnetic field "), parts.length ? parts.join("; ") : "undisturbed");
  }

  // a clipped gyro loses rotation the live filter cannot get back: the joints below that
  // segment are off (tens of degrees on a ±250 °/s shank in a brisk swing) until a stance
  function saturationItem() {
    const range = gyroRange ? `±${gyroRange} °/s` : "its range";
    return h("span", { class: "link-item mag-warn", id: "live-saturation",
      title: `the gyro clipped at ${range}: the rotation beyond it is lost, so the joint angles `
        + "below these segments are unreliable while it lasts (an attached full-rate recording "
        + "is re-estimated in the session's analysis; for gait use ±500 °/s or more)" },
    h("span", { class: "muted" }, "gyro saturated "),
    `${gyroSaturated.map(label).join(", ")} (clips at ${range}: joint angles unreliable)`);
  }

  // ---- WebSocket: ack every message, or the server sends no more
  function openSocket() {
    socketTimer = 0;
    if (!alive) return;
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    ws = new WebSocket(`${proto}//${location.host}/api/live/ws?display_hz=${DISPLAY_HZ}`);
    ws.onmessage = (ev) => {
      ws.send("ack");
      let m;
      try { m = JSON.parse(ev.data); } catch { return; }
      if (m.withheld) return;  // another clinician's capture: nothing of it
      if (m.connected === false) {  // nothing connected: no link to show, not the last one seen
        if (lastLink && !watch) { lastLink = null; renderLink(); }
        return;
      }
      if (!m.link) return;  // no capture yet: nothing but the tick
      // the server sends its newest state every display tick, new or not: silence is no
      // new frame, not no message
      if (m.frames !== lastFrames) { lastFrames = m.frames; lastMsg = performance.now(); }
      lastLink = m.link;
      magDisturbed = Array.isArray(m.mag_disturbed) ? m.mag_disturbed : [];
      gyroSaturated = Array.isArray(m.gyro_saturated) ? m.gyro_saturated : [];
      gyroRange = m.gyro_range_dps || null;
      if (m.session_id) sessionId = m.session_id;
      // a new capture starts a new picture (the first messages may still carry the old one)
      if (m.session_id !== plotSession) { plotSession = m.session_id; buffer = []; resetPlots(); }
      if (connected && m.tick !== lastTick && m.time_s !== null && m.joints
        && Object.keys(m.joints).length) {
        lastTick = m.tick;
        buffer.push(m);
      }
    };
    ws.onclose = (ev) => {
      ws = null;
      if (closedForAuth(ev)) return;  // 4401: the sign-in or review link has ended
      // another clinician's capture refuses this socket (403): poll() reopens it once it ends
      if (alive && !withheld) socketTimer = setTimeout(openSocket, 1000);
    };
  }

  // ---- rolling plots: batched extendTraces at 10 Hz, maxPoints keeps the last 10 s
  // the knees from the hinge (traces 3–5): flexion from the gyros and accelerometers alone,
  // adduction and rotation with the shank's heading relative to the thigh from the hinge
  const isKnee = (j) => j.endsWith("_knee");
  const HINGE_COLUMNS = [0, 1, 2];
  const hingeName = (j, i) => `${COLUMN_LABEL[columnsOf(j)[i]]}, ${i === 0 ? "no magnetometer"
    : "heading from the hinge"}`;
  async function initPlots() {
    await Promise.all(JOINTS.map((j) => draw(plots[j], [...columnsOf(j).map((c, i) => ({
      type: "scatter", mode: "lines", x: [], y: [], name: COLUMN_LABEL[c],
      line: { color: colourOf(j), width: i === 0 ? 2 : 1.4, dash: COLUMN_DASH[i] },
      hovertemplate: "%{y:.1f}°" })), ...(isKnee(j) ? HINGE_COLUMNS.map((i) => ({
      type: "scatter", mode: "lines", x: [], y: [], name: hingeName(j, i),
      line: { color: HINGE_COLOUR, width: 1.2, dash: COLUMN_DASH[i] }, hovertemplate: "%{y:.1f}°" })) : [])],
    { ...timeLayout({ xTitle: j.endsWith("ankle") ? "time (s)" : "",
      range: [0, WINDOW_S], height: undefined }), shapes: [] })));
  }
  let pointCount = 0;
  let plotSession = null;
  function resetPlots() {
    pointCount = 0;
    for (const j of JOINTS) {
      if (!isDrawn(plots[j])) continue;
      const n = plots[j].data.length;
      window.Plotly.restyle(plots[j], { x: Array.from({ length: n }, () => []),
        y: Array.from({ length: n }, () => []) });
      plots[j].dataset.points = "0";
    }
  }
  function flush() {
    if (!buffer.length || !window.Plotly) return;
    const msgs = buffer;
    buffer = [];
    const tEnd = msgs[msgs.length - 1].time_s;
    pointCount = Math.min(MAX_POINTS, pointCount + msgs.length);
    for (const j of JOINTS) {
      if (!isDrawn(plots[j])) continue;
      const cols = columnsOf(j);
      const x = cols.map(() => msgs.map((m) => m.time_s));
      const y = cols.map((_, i) => msgs.map((m) => (m.joints[j] ? m.joints[j][i] : null)));
      const traces = cols.map((_, i) => i);
      if (isKnee(j)) {  // null until the knee's hinge axes are known: no line yet
        for (const [k, i] of HINGE_COLUMNS.entries()) {
          x.push(msgs.map((m) => m.time_s));
          y.push(msgs.map((m) => (m.hinge_knees && m.hinge_knees[j] ? m.hinge_knees[j][i] : null)));
          traces.push(cols.length + k);
        }
      }
      window.Plotly.extendTraces(plots[j], { x, y }, traces, MAX_POINTS);
      // always exactly the last 10 s, whatever the points' spacing
      window.Plotly.relayout(plots[j], { "xaxis.range": [tEnd - WINDOW_S, tEnd] });
      plots[j].dataset.points = String(pointCount * cols.length);
      if (isKnee(j)) {  // how many hinge points the plot holds now (the last 10 s)
        const d = plots[j].data;
        plots[j].dataset.hingePoints = String(HINGE_COLUMNS.reduce((n, _, k) =>
          n + d[cols.length + k].y.filter((v) => v !== null && v !== undefined).length, 0));
      }
    }
    plotNote.textContent = "";
  }

  // ---- check + state: /api/live/status says whether a capture runs (the check answers 409
  // otherwise, which the browser would log as an error every second)
  // a watcher follows one capture: status only (the check is the operator's)
  async function pollWatched() {
    if (!alive) return;
    let st = null;
    try { st = await getJSON("/api/live/status"); } catch (e) {
      if (e.status === 401 || !alive) return;  // 401: the page leaves this view
      if (e.status !== 403) { pollTimer = setTimeout(pollWatched, 1000); return; }
    }
    if (!alive) return;
    // 403 for a review link: no capture of its session runs any more
    if (!st || !st.active || !st.recording || (st.session_id && st.session_id !== watch)) {
      setState(false, false);
      onEnd();
      return;
    }
    if (st.link) lastLink = { ...lastLink, ...st.link };
    setState(true, true);
    pollTimer = setTimeout(pollWatched, 1000);
  }

  function showCheckText(...body) {
    checkBody.replaceChildren(h("h2", {}, "Pre-recording check"), ...body);
  }

  async function poll() {
    if (!alive) return;
    const gen = generation;
    try {
      const st = await getJSON("/api/live/status");
      if (gen !== generation) throw new Error("stale");
      // another clinician's capture (withheld), or one shared with this account: not ours to run
      withheld = Boolean(st.withheld || (st.active && st.mine === false));
      if (!withheld && !ws && !socketTimer) openSocket();
      if (withheld) {
        setState(false, false);
        need = [];
        offer.update(need, null);
        connect.disabled = true;
        showCheckText(h("p", { id: "live-withheld" }, "Another clinician's live capture is running on this "
          + "server; it is shown only to them and to whom they share it with. A new capture "
          + "can start once it stops."));
      } else {
        connect.disabled = false;
        if (st.session_id) sessionId = st.session_id;
        if (st.link) lastLink = { ...lastLink, ...st.link };
        setState(Boolean(st.active), Boolean(st.active && st.recording));
      }
      if (connected && !recording && !withheld) {
        const c = await getJSON("/api/live/check");
        if (gen === generation) {
          lastCheck = c;
          // the calibrations the fusion uses now: the check's word per module
          calibrated = Object.values(c.modules || {}).filter((m) => m.calibration
            && m.calibration !== "missing").map((m) => m.module);
          renderCheck(checkBody, c, calibrated);
          need = modulesToCalibrate(c, calibrated);
          offer.update(need, calPanel.busy());
        }
      } else if (recording) {
        offer.update([], null);
        showCheckText(h("p", { id: "live-check-paused" }, "Recording. The check ran before it; "
          + "stop the recording to check again before the next one."));
      } else if (!withheld) {
        need = [];
        lastCheck = null;
        offer.update(need, null);
        showCheckText(h("p", {}, "The suit is not connected. Put the modules on, switch them "
          + "on, then press “Connect”: the check runs before anything is recorded."));
      }
    } catch (e) {
      if (e.status !== 409 && e.message !== "stale") {  // 409: stopped between the two requests; next poll says so
        showCheckText(h("p", { class: "error-text" }, `Check not available: ${e.message}`));
      }
    }
    updateControls();
    clearTimeout(pollTimer);  // refreshCheck may have run a poll beside this one
    if (alive) pollTimer = setTimeout(poll, 1000);
  }
  function refreshCheck() { clearTimeout(pollTimer); poll(); }

  // the scene may not exist for a moment after the start: retry while recording
  async function openViewer() {
    viewer = new Viewer(viewerBox, "/api/live/viewer");
    const mine = viewer;
    if (!(await mine.open()) && recording && viewer === mine && alive) {
      mine.close(); viewer = null;
      setTimeout(() => { if (recording && !viewer && alive) openViewer(); }, 2000);
    }
  }

  // the buttons follow the state: Record waits for the check, markers for a recording
  function updateControls() {
    if (watch) return;
    const ready = Boolean(lastCheck && lastCheck.ready);
    connect.hidden = connected; disconnect.hidden = !connected || recording;
    portLabel.hidden = connected || portSelect.options.length < 2;
    record.hidden = recording; record.disabled = !connected || !ready || withheld;
    recordAnyway.hidden = !connected || recording || ready || !lastCheck;
    stop.hidden = !recording; mark.disabled = !recording; subject.disabled = recording;
    steps.update({ connected, check: lastCheck, need, recording, saved: savedId });
  }

  function setState(on, rec) {
    if (on === connected && rec === recording) return;
    const wasRecording = recording;
    connected = on; recording = on && rec;
    if (!connected) { lastCheck = null; lastLink = null; }
    if (recording) {
      plotNote.textContent = "Joint angles appear once the subject has stood still for the alignment.";
      if (!viewer) openViewer();
    } else if (calPanel.busy() && (!connected || wasRecording)) calPanel.cancel();  // no frames arrive any more
    if (!recording && viewer) {
      viewer.close(); viewer = null;
      viewerBox.replaceChildren(h("div", { class: "viewer-placeholder" }, connected
        ? "The 3D view follows the patient while recording." : "Not connected."));
    } else if (!recording && !viewer && connected) {
      viewerBox.replaceChildren(h("div", { class: "viewer-placeholder" },
        "The 3D view follows the patient while recording."));
    }
    updateControls();
    renderLink();
  }

  async function loadPorts() {
    try {
      const ports = await getJSON("/api/live/ports");
      portSelect.replaceChildren(...ports.map((p) => h("option", { value: p.device, selected: p.configured },
        `${p.device} — ${p.description}`)));
    } catch { portSelect.replaceChildren(); }
    updateControls();
  }

  connect.addEventListener("click", async () => {
    connect.disabled = true;
    generation += 1;
    msg.className = ""; msg.textContent = "Connecting…";
    try {
      const r = await postJSON("/api/live/connect", portSelect.value ? { port: portSelect.value } : {});
      msg.textContent = `Connected to ${r.port}: the pre-recording check runs.`;
      calibrated = null; lastCheck = null; savedId = null;
      setState(true, false);
    } catch (e) {
      msg.textContent = e.status === 409 ? "The suit is connected already — showing it." : `Cannot connect: ${e.message}`;
      msg.className = e.status === 409 ? "" : "error-text";
    } finally { connect.disabled = false; refreshCheck(); }
  });
  async function startRecording() {
    record.disabled = true; recordAnyway.disabled = true;
    generation += 1;
    if (calPanel.busy()) await calPanel.cancel();
    try {
      const r = await postJSON("/api/live/record", subject.value.trim() ? { subject_code: subject.value.trim() } : {});
      sessionId = r.session_id;
      msg.className = ""; msg.textContent = `Recording from ${r.port}.`;
      setState(true, true);
    } catch (e) {
      msg.className = "error-text"; msg.textContent = `Cannot record: ${e.message}`;
    } finally { recordAnyway.disabled = false; updateControls(); refreshCheck(); }
  }
  record.addEventListener("click", startRecording);
  recordAnyway.addEventListener("click", startRecording);
  stop.addEventListener("click", async () => {
    stop.disabled = true;
    generation += 1;
    try {
      // the suit stays connected: the next trial can be checked and recorded
      const r = await postJSON("/api/live/stop", { keep_connected: true, session_id: sessionId });
      savedId = r.session_id;
      setState(Boolean(r.connected), false);
      msg.className = "ok-text";
      msg.replaceChildren("Recording saved. ", h("a", { href: `#/session/${r.session_id}`, id: "live-session-link" },
        "Open session"));
    } catch (e) {
      msg.className = "error-text"; msg.textContent = `Cannot stop: ${e.message}`;
    } finally { stop.disabled = false; refreshCheck(); }
  });
  disconnect.addEventListener("click", async () => {
    disconnect.disabled = true;
    generation += 1;
    if (calPanel.busy()) await calPanel.cancel();
    try {
      await postJSON("/api/live/stop", {});
      setState(false, false);
      msg.className = "";
      msg.replaceChildren("Disconnected.", ...(savedId ? [" ", h("a", { href: `#/session/${savedId}`,
        id: "live-session-link" }, "Open the recorded session")] : []));
    } catch (e) {
      msg.className = "error-text"; msg.textContent = `Cannot disconnect: ${e.message}`;
    } finally { disconnect.disabled = false; refreshCheck(); }
  });
  mark.addEventListener("click", async () => {
    try {
      const r = await postJSON("/api/live/marker", { label: markLabel.value.trim() || "event" });
      msg.className = ""; msg.textContent = `Marker “${r.label}” at ${Number(r.t_s).toFixed(2)} s`;
    } catch (e) { msg.className = "error-text"; msg.textContent = `Marker not saved: ${e.message}`; }
  });

  renderLink();
  initPlots();
  openSocket();
  if (watch) pollWatched(); else { loadPorts(); poll(); }
  const flushTimer = setInterval(flush, 100);
  const watchdog = setInterval(renderLink, 250);
  return () => {
    alive = false;
    clearInterval(flushTimer); clearInterval(watchdog);
    clearTimeout(pollTimer); clearTimeout(socketTimer);
    if (ws) { ws.onclose = null; ws.close(); }
    if (viewer) viewer.close();
    calPanel.destroy();
    JOINTS.forEach((j) => purge(plots[j]));
  };
}
