// The figure-eight's coverage as a ring of eight cells: one per octant of field directions.
// The server reports how many octants were visited, not which, so the ring fills in order —
// the operator reads "how much is left", which is all the count can say.
import { h } from "./dom.js";

const NS = "http://www.w3.org/2000/svg";
const R_OUT = 44;
const R_IN = 28;
const GAP_DEG = 4;

function svg(tag, attrs) {
  const el = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, String(v));
  return el;
}

function point(r, deg) {
  const a = (deg - 90) * Math.PI / 180;  // 0° at the top, clockwise
  return `${(50 + r * Math.cos(a)).toFixed(2)} ${(50 + r * Math.sin(a)).toFixed(2)}`;
}

function cellPath(i) {
  const a0 = i * 45 + GAP_DEG / 2;
  const a1 = (i + 1) * 45 - GAP_DEG / 2;
  return `M ${point(R_OUT, a0)} A ${R_OUT} ${R_OUT} 0 0 1 ${point(R_OUT, a1)} `
    + `L ${point(R_IN, a1)} A ${R_IN} ${R_IN} 0 0 0 ${point(R_IN, a0)} Z`;
}

/** `{ el, set(n) }`: el carries data-octants = n (0..8) for tests and assistive text. */
export function octantRing(id) {
  const cells = Array.from({ length: 8 }, (_, i) => svg("path", { d: cellPath(i), class: "octant" }));
  const text = svg("text", { x: 50, y: 50, "text-anchor": "middle", "dominant-baseline": "central",
    class: "octant-count" });
  const pic = svg("svg", { viewBox: "0 0 100 100", width: 96, height: 96, "aria-hidden": "true" });
  pic.append(...cells, text);
  const el = h("div", { id, class: "octant-ring", role: "img", "data-octants": 0 }, pic);
  function set(n) {
    const k = Math.max(0, Math.min(8, Math.round(Number(n) || 0)));
    cells.forEach((c, i) => c.classList.toggle("on", i < k));
    text.textContent = `${k}/8`;
    el.dataset.octants = String(k);
    el.setAttribute("aria-label", `${k} of 8 field directions covered`);
  }
  set(0);
  return { el, set };
}
