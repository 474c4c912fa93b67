// The session clock and its bar: play/pause, scrubber over the timeline's t0..t1, speed,
// loop, event marks and still periods above the scrubber, keyboard. Everything that follows
// the cursor (3D model, plot cursors, readout) subscribes; the clock never knows who listens.
import { h, clear, formatTime } from "./dom.js";

const SPEEDS = [0.25, 0.5, 1, 2, 4];

export class Playback {
  constructor(t0, t1, frame) {
    this.t0 = t0; this.t1 = t1; this.t = t0; this.frame = frame;
    this.playing = false; this.speed = 1; this.loop = false;
    this.listeners = new Set();
    this._raf = 0; this._last = 0;
  }
  subscribe(fn) { this.listeners.add(fn); return () => this.listeners.delete(fn); }
  _emit() { for (const fn of this.listeners) fn(this.t, this.playing); }
  seek(t) {
    this.t = Math.min(this.t1, Math.max(this.t0, t));
    this._emit();
  }
  step(dt) { if (this.playing) this.pause(); this.seek(this.t + dt); }
  play() {
    if (this.playing) return;
    if (this.t >= this.t1) this.t = this.t0;  // play at the end starts over
    this.playing = true;
    this._last = performance.now();
    this._raf = requestAnimationFrame((now) => this._tick(now));
    this._emit();
  }
  pause() {
    if (!this.playing) return;
    this.playing = false;
    cancelAnimationFrame(this._raf);
    this._emit();  // playing=false: listeners draw the exact position
  }
  toggle() { if (this.playing) this.pause(); else this.play(); }
  _tick(now) {
    if (!this.playing) return;
    // real elapsed time × speed, capped so a backgrounded tab does not jump ahead
    const dt = Math.min(0.25, (now - this._last) / 1000) * this.speed;
    this._last = now;
    let t = this.t + dt;
    if (t >= this.t1) {
      if (this.loop) t = this.t0 + ((t - this.t1) % Math.max(1e-6, this.t1 - this.t0));
      else { this.t = this.t1; this.pause(); return; }
    }
    this.t = t;
    this._emit();
    this._raf = requestAnimationFrame((n) => this._tick(n));
  }
  destroy() { this.playing = false; cancelAnimationFrame(this._raf); this.listeners.clear(); }
}

/** The bar; `onMarker(label)` adds an event at the cursor (returns a promise); none: no
 * marker controls (a read-only reviewer). `onDeleteMarker(ev)` deletes one (a promise). */
export function playbackBar(pb, { onMarker, onDeleteMarker = null }) {
  const play = h("button", { id: "play", class: "button primary", type: "button",
    "aria-label": "Play (space)", title: "Play / pause (space)" }, "▶ Play");
  const scrubber = h("input", { type: "range", id: "scrubber", min: pb.t0, max: pb.t1,
    step: "any", value: pb.t, "aria-label": "Time (←/→ one frame, shift: one second)" });
  const readout = h("span", { id: "time-readout", class: "time-readout" });
  const speed = h("select", { id: "speed", "aria-label": "Speed" },
    SPEEDS.map((s) => h("option", { value: s, selected: s === 1 }, `${s}×`)));
  const loop = h("input", { type: "checkbox", id: "loop" });
  const marks = h("div", { class: "timeline-marks", id: "timeline-marks", "aria-hidden": "true" });
  const label = h("input", { type: "text", id: "marker-label", value: "event", size: 10,
    "aria-label": "Marker label" });
  const markBtn = h("button", { id: "add-marker", class: "button", type: "button",
    title: "Add an event marker at the cursor" }, "+ Marker");
  const markMsg = h("span", { class: "muted small", id: "marker-status", "aria-live": "polite" });
  // every marker, also one whose time is no number (an older server stored 1e999): deletable
  const markItems = h("ul", { class: "marker-items", id: "marker-items" });
  const markSummary = h("summary", { id: "marker-summary", title: "The session's markers" },
    "Markers (0)");
  const markList = h("details", { class: "marker-list", id: "marker-list" }, markSummary,
    markItems);

  const bar = h("div", { class: "playback-bar", id: "playback-bar", role: "region",
    "aria-label": "Playback" },
  play,
  h("div", { class: "scrub-wrap" }, marks, scrubber),
  readout,
  h("label", { class: "inline" }, "Speed ", speed),
  h("label", { class: "inline" }, loop, " Loop"),
  onMarker ? h("span", { class: "marker-group" }, label, markBtn, markList, markMsg) : null);

  const update = (t, playing) => {
    if (document.activeElement !== scrubber || playing) scrubber.value = String(t);
    readout.textContent = `${formatTime(t)} / ${formatTime(pb.t1)}`;
    play.textContent = playing ? "❚❚ Pause" : "▶ Play";
    play.setAttribute("aria-label", playing ? "Pause (space)" : "Play (space)");
  };
  pb.subscribe(update);
  update(pb.t, false);

  play.addEventListener("click", () => pb.toggle());
  scrubber.addEventListener("input", () => { pb.pause(); pb.seek(Number(scrubber.value)); });
  speed.addEventListener("change", () => { pb.speed = Number(speed.value); });
  loop.addEventListener("change", () => { pb.loop = loop.checked; });
  markBtn.addEventListener("click", async () => {
    markBtn.disabled = true;
    try {
      await onMarker(label.value.trim() || "event", pb.t);
      markMsg.textContent = `marker at ${pb.t.toFixed(2)} s`;
    } catch (e) {
      markMsg.textContent = `marker not saved: ${e.message}`;
    } finally { markBtn.disabled = false; }
  });

  const onKey = (ev) => {
    const tag = ev.target && ev.target.tagName;
    const typing = (tag === "INPUT" && ev.target !== scrubber && ev.target.type !== "checkbox")
      || tag === "TEXTAREA" || tag === "SELECT" || (ev.target && ev.target.isContentEditable);
    if (typing || ev.ctrlKey || ev.metaKey || ev.altKey) return;
    if (ev.key === " " || ev.code === "Space") {
      ev.preventDefault();  // also keeps a focused button from "clicking" a second time
      pb.toggle();
    } else if (ev.key === "ArrowLeft" || ev.key === "ArrowRight") {
      ev.preventDefault();  // the scrubber's own arrow step would differ from ours
      const dir = ev.key === "ArrowLeft" ? -1 : 1;
      pb.step(dir * (ev.shiftKey ? 1 : pb.frame));
    }
  };
  document.addEventListener("keydown", onKey);

  return {
    el: bar,
    setTimeline(tl) {
      clear(marks);
      const span = Math.max(1e-6, pb.t1 - pb.t0);
      const pct = (t) => `${(100 * (t - pb.t0) / span).toFixed(3)}%`;
      for (const [a, b] of tl.still_periods || []) {
        marks.append(h("span", { class: "mark-still", title: `still ${a.toFixed(1)}–${b.toFixed(1)} s`,
          style: { left: pct(a), width: `${(100 * (b - a) / span).toFixed(3)}%` } }));
      }
      for (const [a, b] of tl.gaps || []) {
        marks.append(h("span", { class: "mark-gap", title: `no data ${a.toFixed(2)}–${b.toFixed(2)} s `
          + "(a gap in time: the orientation started afresh after it)",
          style: { left: pct(a), width: `max(2px, ${(100 * (b - a) / span).toFixed(3)}%)` } }));
      }
      const events = tl.events || [];
      for (const ev of events) {
        if (!Number.isFinite(ev.t_s)) continue;  // listed below, not placed
        marks.append(h("span", { class: "mark-event", title: `${ev.label} at ${ev.t_s.toFixed(2)} s`,
          style: { left: pct(ev.t_s) } }));
      }
      markSummary.textContent = `Markers (${events.length})`;
      clear(markItems);
      for (const ev of events) {
        const when = Number.isFinite(ev.t_s) ? `${ev.t_s.toFixed(2)} s` : "time unknown";
        const del = onDeleteMarker && ev.id ? h("button", { class: "button small", type: "button",
          "data-marker-id": ev.id, title: "Delete this marker",
          "aria-label": `Delete marker ${ev.label} at ${when}` }, "✕") : null;
        if (del) {
          del.addEventListener("click", async () => {
            del.disabled = true;
            try {
              await onDeleteMarker(ev);
              markMsg.textContent = `marker ${ev.label} deleted`;
            } catch (e) {
              del.disabled = false;
              markMsg.textContent = `marker not deleted: ${e.message}`;
            }
          });
        }
        markItems.append(h("li", {}, h("span", {}, `${ev.label} · ${when}`), del));
      }
      if (!events.length) markItems.append(h("li", { class: "muted" }, "none yet"));
    },
    destroy() { document.removeEventListener("keydown", onKey); },
  };
}
