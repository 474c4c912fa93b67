// Keeps the 3D view's iframe at least MIN_WIDTH CSS pixels wide inside a narrower box, scaled
// down to fit. viser switches to its phone layout below 576 px (Mantine's xs breakpoint): a
// bottom sheet, open, that covers the model — the live view's 3D column is narrower than that
// at 1366×768. Scaling keeps the desktop layout (panel minimised); pointer input still maps.
const MIN_WIDTH = 600;

/** Fit `frame` into `box` now and on every resize; returns the function that stops it. */
export function fitFrame(box, frame) {
  function fit() {
    const w = box.clientWidth;
    const hgt = box.clientHeight;
    if (!w || !hgt) return;  // hidden tab: measured again when shown (the observer fires)
    const scale = Math.min(1, w / MIN_WIDTH);
    Object.assign(frame.style, scale < 1 ? {
      width: `${MIN_WIDTH}px`, height: `${hgt / scale}px`,
      transform: `scale(${scale})`, transformOrigin: "0 0",
    } : { width: "100%", height: "100%", transform: "", transformOrigin: "" });
    frame.dataset.scale = scale.toFixed(3);
  }
  const observer = new ResizeObserver(fit);
  observer.observe(box);
  fit();
  return () => observer.disconnect();
}
