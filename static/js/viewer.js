// The 3D view: a same-origin iframe of the server's viser scene plus its control WebSocket.
// Cursor messages are coalesced: at most one in flight (the server answers each with the
// applied time) and at most ~60 per second, so a fast scrub never queues up stale times.
import { postJSON, deleteKeepalive } from "./api.js";
import { closedForAuth, closedForWithdrawal } from "./principal.js";
import { stillSignedIn } from "./auth.js";
import { h, clear } from "./dom.js";
import { fitFrame } from "./frame_fit.js";

const MIN_INTERVAL_MS = 1000 / 60;
const REPLY_TIMEOUT_MS = 250;

export class Viewer {
  /** `createUrl`: POST endpoint that makes the scene (session or live). */
  constructor(container, createUrl) {
    this.container = container; this.createUrl = createUrl;
    this.info = null; this.ws = null; this.closed = false;
    this.pending = null; this.inFlight = 0; this.lastSent = 0; this.timer = 0;
    this.toggles = {};
    this._unfit = () => {};
    this._onHide = () => this.close();
    window.addEventListener("pagehide", this._onHide);
  }

  async open() {
    this._unfit();
    clear(this.container);
    this.container.append(h("div", { class: "viewer-placeholder", id: "viewer-status" },
      "Opening the 3D view…"));
    try {
      this.info = await postJSON(this.createUrl, {});
    } catch (e) {
      clear(this.container);
      this.container.append(h("div", { class: "viewer-placeholder", id: "viewer-status" },
        `3D view not available: ${e.message}`));
      return false;
    }
    if (this.closed) { this._delete(); return false; }
    clear(this.container);
    const frame = h("iframe", { id: "viewer-frame", src: this.info.url,
      title: "3D view of the subject", loading: "eager" });
    this.container.append(frame);
    this._unfit = fitFrame(this.container, frame);
    this._connect();
    if (this.onInfo) this.onInfo(this.info);
    return true;
  }

  _connect() {
    if (!this.info || !this.info.control || this.closed) return;
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(`${proto}//${location.host}${this.info.control}`);
    let opened = false;
    this.ws = ws;
    ws.onopen = () => {
      opened = true;
      for (const [k, v] of Object.entries(this.toggles)) ws.send(JSON.stringify({ [k]: v }));
      this.inFlight = 0;
      this._flush();
    };
    ws.onmessage = () => { this.inFlight = 0; this._flush(); };
    ws.onclose = async (ev) => {
      if (this.ws === ws) this.ws = null;
      if (this.closed || closedForAuth(ev)) return;  // 4401: the sign-in or link has ended
      if (closedForWithdrawal(ev)) { this._gone(ev.reason); return; }  // 4403: not shared now
      // refused at the handshake (the browser says only 1006): still signed in? a 401 here
      // ends the sign-in page-wide; otherwise the scene may be restarting
      if (!opened && !(await stillSignedIn())) return;
      if (!this.closed) setTimeout(() => this._connect(), 1000);
    };
  }

  /** The scene was closed by the server for good: say why instead of reconnecting. */
  _gone(reason) {
    this.info = null;  // the server already closed it: nothing to delete
    this.close();
    clear(this.container);
    this.container.append(h("div", { class: "viewer-placeholder", id: "viewer-status" },
      `3D view closed: ${reason}`));
  }

  setTime(t) { this.pending = t; this._flush(); }

  setToggle(name, on) {
    this.toggles[name] = on;
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify({ [name]: on }));
  }

  _flush() {
    clearTimeout(this.timer);
    if (this.pending === null || !this.ws || this.ws.readyState !== WebSocket.OPEN) return;
    const now = performance.now();
    const wait = Math.max(MIN_INTERVAL_MS - (now - this.lastSent),
      this.inFlight ? REPLY_TIMEOUT_MS - (now - this.inFlight) : 0);
    if (wait > 0) { this.timer = setTimeout(() => this._flush(), wait); return; }
    this.ws.send(JSON.stringify({ t: this.pending }));
    this.pending = null;
    this.lastSent = now; this.inFlight = now;
  }

  _delete() {
    if (!this.info || !this.info.viewer_id) return;
    // keepalive: the DELETE still goes out while the page unloads
    deleteKeepalive(`/api/viewers/${this.info.viewer_id}`);
    this.info = null;
  }

  close() {
    if (this.closed) return;
    this.closed = true;
    clearTimeout(this.timer);
    this._unfit();
    window.removeEventListener("pagehide", this._onHide);
    if (this.ws) { this.ws.onclose = null; this.ws.close(); this.ws = null; }
    this._delete();
  }
}

/** Checkboxes for the scene's toggles, sent on the control socket; `refName`: the
 * recording's reference by name ("Xsens filter", "on-chip DMP"), null if it has none. */
export function viewerToggles(viewer, refName = null) {
  const boxes = {};
  const box = (name, text, on) => {
    const cb = h("input", { type: "checkbox", id: `toggle-${name}`, checked: on });
    cb.addEventListener("change", () => viewer.setToggle(name, cb.checked));
    boxes[name] = cb;
    return h("label", { class: "inline", id: `toggle-${name}-label` }, cb, ` ${text}`);
  };
  // a recording without a reference has no ghost to show: say so instead of a dead switch
  viewer.onInfo = (info) => {
    const ghost = boxes.ghost;
    ghost.disabled = info.ghost_available === false;
    ghost.parentElement.title = ghost.disabled ? "this recording has no reference to show"
      : `the ${refName || "reference"}'s orientations, translucent`;
  };
  return h("div", { class: "viewer-toggles" }, box("ghost", refName ? `Reference ghost (${refName})`
    : "Reference ghost", false),
    box("axes", "Sensor axes", false), box("trails", "Trajectories", false));
}

