// Series for one kind of a session: the full range once (≈1500 points) and, after a zoom,
// the visible window again at the same point budget so detail appears (t0/t1).
import { getJSON, query } from "./api.js";

export const MAX_POINTS = 1500;

export class SeriesSource {
  constructor(sessionId, kind) {
    this.sessionId = sessionId; this.kind = kind;
    this.full = null; this.window = null; this.error = null;
  }
  url(range) {
    const pad = range ? 0.1 * (range[1] - range[0]) : 0;  // a little beyond: small pans
    return `/api/sessions/${this.sessionId}/series${query({ kind: this.kind,
      max_points: MAX_POINTS, t0: range ? Math.max(0, range[0] - pad).toFixed(3) : undefined,
      t1: range ? (range[1] + pad).toFixed(3) : undefined })}`;
  }
  async loadFull() {
    if (!this.full) {
      try { this.full = await getJSON(this.url(null)); } catch (e) { this.error = e; throw e; }
    }
    return this.full;
  }
  /** The best data for a range: null → the full range. */
  async load(range) {
    if (!range) { this.window = null; return this.loadFull(); }
    this.window = await getJSON(this.url(range));
    return this.window;
  }
  current() { return this.window || this.full; }
  /** The series dict that covers time t best (the zoomed window when t is inside it). */
  seriesAt(t) {
    const w = this.window;
    if (w && w.t_range && t >= w.t_range[0] && t <= w.t_range[1]) return w.series;
    return this.full ? this.full.series : null;
  }
}
