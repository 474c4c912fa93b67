// Export: the files a clinician takes elsewhere. Links the running server does not offer
// (yet) are shown as unavailable rather than answering 404 on click.
import { hasRoute } from "./api.js";
import { h } from "./dom.js";

const EXPORTS = [
  ["session", "Session file (.gaitdash.zip)", "the recording with its calibration: re-import "
    + "it into any gaitdash", "session.gaitdash.zip"],
  ["angles.csv", "Joint and segment angles (CSV)", "one row per sample, unit-labelled columns, "
    + "for spreadsheets; the knees also by the hinge (no magnetometer)", "angles.csv"],
  ["opensense.sto", "OpenSense orientations (.sto)", "segment orientations for OpenSim's "
    + "inverse kinematics", "opensense.sto"],
  ["playback.html", "Standalone 3D playback (HTML)", "one file that plays the 3D model in any "
    + "browser, offline — for a remote physiotherapist", "playback.html"],
  ["raw", "Raw capture", "the bytes as received (live sessions and uploads)", null],
];

export function exportTab(ctx) {
  const list = h("ul", { class: "export-list", id: "export-list" });
  const el = h("div", { class: "tab-panel export" }, h("h2", {}, "Downloads"), list);
  let built = false;
  async function build() {
    for (const [path, title, why, file] of EXPORTS) {
      const url = `/api/sessions/${ctx.id}/export/${path}`;
      const ok = await hasRoute(`/api/sessions/{session_id}/export/${path}`);
      list.append(h("li", { "data-export": path },
        ok ? h("a", { href: url, download: file ? `${ctx.id}-${file}` : true, class: "button" }, title)
          : h("span", { class: "button disabled", "aria-disabled": "true" }, title),
        h("span", { class: "muted" }, ` ${why}`),
        ok ? null : h("span", { class: "error-text" }, " — not available on this server yet")));
    }
  }
  return {
    el,
    show() { if (!built) { built = true; build(); } },
    hide() {}, onTime() {}, onTimeline() {}, destroy() {},
  };
}
