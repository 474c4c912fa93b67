// Hash routing: #/ sessions, #/session/<id>, #/live, #/account, #/accounts, and #/review/<token>
// (a review link, exchanged for the cookie and removed from the address at once). Nothing is
// shown before the server says who is signed in; each view mounts into #app and returns its
// teardown, so sockets, timers and 3D viewers never outlive the view that opened them.
import { mountSessions } from "./sessions.js";
import { mountSessionView } from "./session_view.js";
import { mountLive } from "./live.js";
import { mountSignIn, sentence } from "./signin.js";
import { mountAccount } from "./account.js";
import { mountAccounts } from "./accounts.js";
import { renderTopbar, markNav } from "./topbar.js";
import { whoAmI, openReviewLink, signOut, watchSignIn, unwatchSignIn } from "./auth.js";
import { current, onEnded, onWithdrawn } from "./principal.js";
import { h, clear } from "./dom.js";

const REVIEW = /^#\/review\/([\w-]+)/;
const root = document.getElementById("app");
let teardown = null;
let signInUp = false;  // the sign-in view is showing: a hash change keeps what was typed
let withdrawn = null;  // why the session shown was withdrawn: said once above the list
let settling = true;   // asking the server who this is (start, a review link): wait for it

function unmount() {
  if (teardown) { try { teardown(); } catch (e) { console.warn("teardown", e); } }
  teardown = null;
  signInUp = false;
  clear(root);
}

function say(...children) {
  root.append(h("section", { class: "card notice-page", id: "page-notice" }, ...children));
}

function route() {
  const hash = location.hash || "#/";
  const review = hash.match(REVIEW);
  if (review) { openReview(review[1]); return; }
  if (settling) return;  // the answer routes
  const me = current();
  if (!me) { if (!signInUp) showSignIn(); return; }
  unmount();
  const reviewer = me.role === "reviewer";
  let nav = null;
  let m;
  if ((m = hash.match(/^#\/session\/([\w-]+)(?:\/(\w+))?/))) {
    if (reviewer && m[1] !== me.session_scope) reviewOnly(me);
    else teardown = mountSessionView(root, m[1], m[2]);
  } else if (reviewer) {
    reviewOnly(me);
  } else if (hash.startsWith("#/live")) {
    nav = "live";
    teardown = mountLive(root);
  } else if (hash === "#/account") {
    nav = "account";
    teardown = mountAccount(root);
  } else if (hash === "#/accounts") {
    nav = "accounts";
    if (me.role === "admin") teardown = mountAccounts(root);
    else say(h("h1", {}, "Accounts are managed by an administrator"), h("p", {}, h("a", { href: "#/" }, "Sessions")));
  } else if (hash === "#/" || hash === "#") {
    nav = "sessions";
    teardown = mountSessions(root);
    if (withdrawn) {
      root.prepend(h("div", { class: "notice warn", id: "access-notice", role: "status" },
        h("strong", {}, "Access withdrawn"), h("p", {}, `${sentence(withdrawn)}.`)));
      withdrawn = null;
    }
  } else {
    root.append(h("p", { class: "pad" }, "No such page. ", h("a", { href: "#/" }, "Sessions")));
  }
  markNav(nav);
}

function reviewOnly(me) {
  say(h("h1", { id: "review-only" }, "This review link shows one session only"),
    h("p", {}, "A review link opens one recorded session, read-only. ",
      h("a", { href: `#/session/${me.session_scope}` }, "Back to the session")));
}

function showSignIn({ notice = null, formHidden = false } = {}) {
  settling = false;
  unmount();
  renderTopbar(null, { onSignOut });
  signInUp = true;
  teardown = mountSignIn(root, { notice, formHidden, onSignedIn: signedIn });
}

function signedIn(me) {
  settling = false;
  document.body.classList.toggle("reviewing", me.role === "reviewer");
  renderTopbar(me, { onSignOut });
  watchSignIn(me);
  signInUp = false;
  route();  // the page asked for before the sign-in
}

async function openReview(token) {
  // the token leaves the address bar (and this history entry) before anything else happens
  history.replaceState(null, "", "#/");
  settling = true;
  unmount();
  unwatchSignIn();
  root.append(h("p", { class: "pad muted", role: "status" }, "Opening the review link…"));
  // the link's cookie would replace a clinician's sign-in in this browser: ask first
  let signedInAs = current();
  if (!signedInAs) { try { signedInAs = await whoAmI(); } catch { signedInAs = null; } }
  if (signedInAs && signedInAs.role !== "reviewer") { askBeforeReview(token, signedInAs); return; }
  exchangeReview(token);
}

function askBeforeReview(token, me) {
  clear(root);
  const go = h("button", { type: "button", class: "button primary", id: "review-go" },
    "Sign out and open the link");
  const stay = h("button", { type: "button", class: "button", id: "review-stay" },
    `Stay signed in as ${me.username}`);
  say(h("h1", { id: "review-confirm" }, "Open this review link here?"),
    h("p", {}, "This browser is signed in as ", h("strong", {}, me.username), ". A review link "
      + "replaces that sign-in: you would be signed out here and see the session as its "
      + "reviewer does. To stay signed in, open the link in a private window instead."),
    h("p", { class: "button-row" }, go, " ", stay));
  stay.addEventListener("click", () => signedIn(me));
  go.addEventListener("click", async () => {
    go.disabled = true; stay.disabled = true;
    try { await signOut(); } catch (e) { console.warn("sign out", e); }
    exchangeReview(token);
  });
}

async function exchangeReview(token) {
  let me;
  try { me = await openReviewLink(token); } catch (e) {
    const gone = e.status === 401;
    showSignIn({ formHidden: true, notice: { kind: "bad", title: gone
      ? "This review link has expired or was revoked" : "The review link could not be opened",
    text: sentence(e.message) } });
    return;
  }
  history.replaceState(null, "", `#/session/${me.session_scope}`);
  signedIn(me);
}

async function onSignOut() {
  const was = current();
  unwatchSignIn();
  unmount();  // the view closes its 3D viewer while its requests still carry the CSRF token
  try { await signOut(); } catch (e) { console.warn("sign out", e); }
  history.replaceState(null, "", "#/");  // the next person signing in starts at the list
  document.body.classList.remove("reviewing");
  showSignIn({ formHidden: was && was.role === "reviewer", notice: was && was.role === "reviewer"
    ? { kind: "ok", title: "You left the review", text: "The link still works until it expires "
      + "or its owner revokes it." }
    : { kind: "ok", title: "You are signed out" } });
}

// a grant withdrawn while its session is open: back to the list, which says so (the session's
// data is no longer this account's to see; the sign-in itself holds)
onWithdrawn((reason) => {
  withdrawn = String(reason || "this session is no longer shared with you")
    .replace(/^access withdrawn:\s*/, "");
  if (location.hash.startsWith("#/session/")) location.hash = "#/";
  else route();
});

onEnded((was, why) => {
  unwatchSignIn();
  document.body.classList.remove("reviewing");
  if (was.role === "reviewer") {
    showSignIn({ formHidden: true, notice: { kind: "bad",
      title: "Access to this session has ended (the link was revoked or expired)",
      text: "This review link has expired or was revoked: ask the clinician who sent it "
        + "for a new one." } });
  } else {
    showSignIn({ notice: { kind: "warn", title: "Your sign-in has ended",
      text: `${endedReason(why)}. Sign in again to continue where you were.` } });
  }
});

/** Why a sign-in ended, in words: a socket's close reason says it ("password changed",
 * "account disabled"); a refused request only that the credential no longer holds. */
function endedReason(why) {
  if (why && why.code === "socket_closed" && why.message) return sentence(why.message);
  return "It expired or was revoked";
}

async function boot() {
  const review = (location.hash || "").match(REVIEW);
  if (review) { openReview(review[1]); return; }
  let me;
  try { me = await whoAmI(); } catch (e) {
    if (e.status === 401) { showSignIn(); return; }
    settling = false;
    clear(root);
    say(h("h1", {}, "The server cannot be reached"), h("p", { class: "error-text" }, e.message),
      h("p", {}, h("button", { type: "button", class: "button", onclick: () => location.reload() },
        "Try again")));
    return;
  }
  signedIn(me);
}

window.addEventListener("hashchange", route);
// Plotly is a classic deferred script; modules run after deferred scripts, so it is loaded.
if (!window.Plotly) console.warn("Plotly did not load: plots will be empty");
boot();
