// Upload: drop zone + file picker → XMLHttpRequest (byte progress = first 20 % of the bar) →
// poll the session every 300 ms (job progress 0..1 = 20..100 %) → "Open session".
// Xsens exports first go past the sensor → segment table: the server inspects each file's
// head (POST /api/sessions/inspect, nothing stored) and offers segments; the user confirms,
// changes or leaves sensors out, and the upload carries the mapping.
import { uploadSession, getJSON, jobFraction } from "./api.js";
import { h, clear } from "./dom.js";
import { mappingTable } from "./sensor_mapping.js";

const UPLOAD_SHARE = 20;  // per cent of the bar the bytes take; the analysis takes the rest
const FORMATS = ["auto", "capture", "csv", "xsens", "session"];
const INSPECT_BYTES = 16 * 1024;  // app.importers.xsens_inspect.HEAD_BYTES: header + column line

export function mountUpload(box, onChanged) {
  const input = h("input", { type: "file", id: "upload-input", multiple: true,
    class: "visually-hidden" });
  const subject = h("input", { type: "text", id: "upload-subject", placeholder: "e.g. P-017",
    autocomplete: "off" });
  const format = h("select", { id: "upload-format" }, FORMATS.map((f) => h("option", { value: f },
    f === "auto" ? "auto-detect" : f)));
  const bar = h("progress", { id: "upload-progress", max: 100, value: 0, "aria-valuemin": 0,
    "aria-valuemax": 100, "aria-valuenow": 0, "aria-label": "Upload and analysis progress" });
  const status = h("div", { id: "upload-status", role: "status", "aria-live": "polite" },
    "No upload yet.");
  const mappingBox = h("div", { id: "upload-mapping", class: "upload-mapping", hidden: true });
  const drop = h("div", { id: "upload-drop", class: "drop-zone", tabindex: 0,
    "aria-label": "Drop a recording file here" },
  h("strong", {}, "Drop a recording here"),
  h("span", { class: "muted" }, "raw capture, device recording, CSV, session export, "
    + "or several Xsens .txt files"),
  h("label", { class: "button", for: "upload-input" }, "Choose file…"), input);

  box.append(h("h2", {}, "Upload a recording"), drop,
    h("div", { class: "upload-fields" },
      h("label", {}, "Subject code (optional) ", subject),
      h("label", {}, "Format ", format)),
    mappingBox, bar, status);

  let alive = true;
  let pollTimer = 0;

  function setBar(pct) {
    const v = Math.round(Math.max(0, Math.min(100, pct)));
    bar.value = v;
    bar.setAttribute("aria-valuenow", String(v));
  }
  function say(text, kind = "") {
    status.className = kind;
    status.replaceChildren(...(Array.isArray(text) ? text : [text]));
  }

  async function start(fileList) {
    if (!fileList || !fileList.length) return;
    const files = Array.from(fileList);  // the input's list empties when its value is reset
    input.value = "";
    clearTimeout(pollTimer);
    closeMapping();
    if (mayBeXsens(files, format.value)) {
      say(`Reading ${files.length} file(s)…`);
      let found;
      try { found = await inspect(files); } catch (e) {
        setBar(0);
        say(describe(e), "error-text");
        return;
      }
      if (found.xsens) { askMapping(files, found); return; }
    }
    await send(files, null);
  }

  // which sensor was where: the table, then "Upload" (checked here, and by the server)
  function askMapping(files, found) {
    const table = mappingTable(found.devices, { id: "upload-map" });
    const problem = h("p", { id: "upload-mapping-problem", class: "error-text", role: "alert",
      hidden: true });
    const go = h("button", { type: "button", class: "button primary", id: "upload-mapped" },
      "Upload with this mapping");
    const cancel = h("button", { type: "button", class: "button", id: "upload-mapping-cancel" },
      "Cancel");
    go.addEventListener("click", () => {
      const wrong = table.problem();
      problem.hidden = !wrong;
      problem.textContent = wrong || "";
      if (wrong) { say("Nothing was uploaded: correct the mapping above.", "error-text"); return; }
      const mapping = table.value();
      closeMapping();
      send(files, mapping);
    });
    cancel.addEventListener("click", () => { closeMapping(); say("Upload cancelled."); });
    const xml = found.mapping_files && found.mapping_files.length
      ? ` Offered from ${found.mapping_files.join(", ")} where it names a sensor.` : "";
    clear(mappingBox).append(h("h3", {}, "Which sensor was on which segment?"),
      h("p", { class: "muted small" }, `${found.devices.length} Xsens sensor(s). Choose each `
        + `one's segment or leave it out (its file is then ignored).${xml}`),
      table.el, problem, h("div", { class: "button-row" }, go, cancel));
    mappingBox.hidden = false;
    say("Choose the segments, then upload.");
    mappingBox.scrollIntoView({ block: "nearest" });
  }

  function closeMapping() { clear(mappingBox); mappingBox.hidden = true; }

  async function send(files, mapping) {
    const form = new FormData();
    for (const f of files) form.append("file", f, f.name);
    form.append("format", mapping ? "xsens" : format.value);
    if (mapping) form.append("mapping", JSON.stringify(mapping));
    if (subject.value.trim()) form.append("subject_code", subject.value.trim());
    const names = Array.from(files, (f) => f.name).join(", ");
    setBar(0);
    say(`Uploading ${names}…`);
    drop.classList.add("busy");
    try {
      const sess = await uploadSession(form, (loaded, total) => {
        setBar(UPLOAD_SHARE * loaded / total);
        if (loaded < total) say(`Uploading ${names}: ${mb(loaded)} of ${mb(total)} MB`);
        else say(`Uploaded ${names}; importing…`);
      });
      setBar(UPLOAD_SHARE);
      onChanged();
      poll(sess.id);
    } catch (e) {
      setBar(0);
      say(describe(e), "error-text");
    } finally {
      drop.classList.remove("busy");
    }
  }

  async function poll(id) {
    if (!alive) return;
    let s;
    try { s = await getJSON(`/api/sessions/${id}`); } catch (e) {
      say(`Could not follow the analysis: ${e.message}`, "error-text"); return;
    }
    if (!alive) return;
    const frac = s.state === "ready" ? 1 : jobFraction(s.job);
    setBar(UPLOAD_SHARE + (100 - UPLOAD_SHARE) * frac);
    if (s.state === "ready") {
      say(["Analysis ready. ", h("a", { href: `#/session/${id}`, id: "upload-open" },
        "Open session")], "ok-text");
      onChanged();
    } else if (s.state === "failed" || s.state === "interrupted") {
      say(`The analysis ${s.state}: ${s.error || (s.job && s.job.error) || "no reason given"}`,
        "error-text");
      onChanged();
    } else {
      const stage = s.job ? s.job.stage : s.state;
      say(`Analysing — ${stage} (${Math.round(100 * frac)} %)`);
      pollTimer = setTimeout(() => poll(id), 300);
    }
  }

  input.addEventListener("change", () => start(input.files));
  drop.addEventListener("dragover", (ev) => { ev.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (ev) => {
    ev.preventDefault();
    drop.classList.remove("over");
    start(ev.dataTransfer.files);
  });
  drop.addEventListener("keydown", (ev) => {
    if (ev.key === "Enter" || ev.key === " ") { ev.preventDefault(); input.click(); }
  });
  return () => { alive = false; clearTimeout(pollTimer); };
}

/** Xsens exports come as .txt files (and an OpenSense .xml): worth asking the server. */
function mayBeXsens(files, fmt) {
  if (fmt !== "auto" && fmt !== "xsens") return false;
  const names = files.map((f) => f.name.toLowerCase());
  return names.some((n) => n.endsWith(".txt")) && names.every((n) => n.endsWith(".txt")
    || n.endsWith(".xml"));
}

/** The server's reading of the set: each export's head only (and the XML whole). */
function inspect(files) {
  const form = new FormData();
  for (const f of files) {
    form.append("file", f.name.toLowerCase().endsWith(".xml") ? f : f.slice(0, INSPECT_BYTES),
      f.name);
  }
  return getJSON("/api/sessions/inspect", { method: "POST", body: form });
}

function mb(n) { return (n / 1048576).toFixed(1); }

function describe(e) {
  if (e.status === 400 && e.code === "bad_mapping") {
    return `The mapping was refused (nothing was stored): ${e.message}`;
  }
  if (e.status === 413) return `The file is too large: ${e.message}`;
  if (e.status === 422) return `The file could not be read: ${e.message}`;
  if (e.status === 415) return `Not an accepted upload: ${e.message}`;
  return `The upload failed: ${e.message}`;
}
