// Hash routing: #/ sessions, #/session/<id>, #/live. Each view mounts into #app and returns
// its teardown, so sockets, timers and 3D viewers never outlive the view that opened them.
import { mountSessions } from "./sessions.js";
import { mountSessionView } from "./session_view.js";
import { mountLive } from "./live.js";
import { h, clear } from "./dom.js";

const root = document.getElementById("app");
let teardown = null;

function route() {
  const hash = location.hash || "#/";
  if (teardown) { try { teardown(); } catch (e) { console.warn("teardown", e); } }
  teardown = null;
  clear(root);
  let m;
  let nav = "sessions";
  if ((m = hash.match(/^#\/session\/([\w-]+)(?:\/(\w+))?/))) {
    teardown = mountSessionView(root, m[1], m[2]);
  } else if (hash.startsWith("#/live")) {
    nav = "live";
    teardown = mountLive(root);
  } else if (hash === "#/" || hash === "#") {
    teardown = mountSessions(root);
  } else {
    root.append(h("p", { class: "pad" }, "No such page. ", h("a", { href: "#/" }, "Sessions")));
  }
  for (const a of document.querySelectorAll("[data-nav]")) {
    a.classList.toggle("active", a.dataset.nav === nav && !hash.startsWith("#/session/"));
  }
}

window.addEventListener("hashchange", route);
// Plotly is a classic deferred script; modules run after deferred scripts, so it is loaded.
if (!window.Plotly) console.warn("Plotly did not load: plots will be empty");
route();
