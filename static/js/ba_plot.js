// One Bland–Altman panel: differences against means as points, bias (solid) and the 95 %
// limits of agreement (dashed) as lines, their confidence intervals as shaded bands — the
// bands say how sure the limits are, which with strides as units (small n_eff) matters.
import { colourOf } from "./conventions.js";
import { draw, PLOT_CONFIG, FONT } from "./plots.js";

export const BA_HEIGHT = 170;

/** `name` picks the side colour; `st` the stats (may be null); `p` {mean, diff} (may be null);
 *  `empty`: what an empty panel says (default "no points"). */
export function drawBA(el, { name, st, p, empty = "no points" }, height = BA_HEIGHT) {
  const colour = colourOf(name);
  const traces = p && p.mean ? [{ type: "scatter", mode: "markers", x: p.mean, y: p.diff,
    marker: { color: colour, size: 3, opacity: 0.45 }, hovertemplate: "mean %{x:.1f}°, "
    + "diff %{y:.2f}°<extra></extra>" }] : [];
  const shapes = [];
  const hline = (y, dash) => {
    if (y === null || y === undefined) return;
    shapes.push({ type: "line", xref: "paper", x0: 0, x1: 1, y0: y, y1: y,
      line: { color: "#1a202c", width: dash ? 1 : 1.5, dash: dash ? "dash" : "solid" } });
  };
  const band = (ci) => {
    if (!Array.isArray(ci) || ci[0] === null || ci[1] === null) return;
    shapes.push({ type: "rect", xref: "paper", x0: 0, x1: 1, y0: ci[0], y1: ci[1],
      fillcolor: "rgba(74, 85, 104, 0.09)", line: { width: 0 }, layer: "below" });
  };
  if (st) {
    band(st.bias_ci); band(st.loa_low_ci); band(st.loa_high_ci);
    hline(st.bias, false); hline(st.loa_low, true); hline(st.loa_high, true);
  }
  const layout = {
    height, font: FONT, showlegend: false, hovermode: "closest",
    paper_bgcolor: "#ffffff", plot_bgcolor: "#ffffff",
    margin: { l: 46, r: 8, t: 6, b: 32 },
    xaxis: { title: { text: "mean (deg)", standoff: 2 }, gridcolor: "#edf2f7", zeroline: false },
    yaxis: { title: { text: "diff (deg)", standoff: 2 }, gridcolor: "#edf2f7", zeroline: false },
    shapes,
  };
  if (!traces.length) {
    layout.annotations = [{ text: empty, xref: "paper", yref: "paper", x: 0.5, y: 0.5,
      showarrow: false, font: { color: "#718096" } }];
  }
  return draw(el, traces, layout, { ...PLOT_CONFIG, modeBarButtons: [["zoom2d", "resetScale2d",
    "toImage"]] });
}
