// Who this page acts for, held in memory only (never localStorage: another script on the
// origin must not find it there): the answer of /api/auth/me or of the sign-in, with the
// CSRF token every change must carry. When the server says the sign-in no longer holds (a 401
// on any call, a WebSocket closed with 4401), `ended` tells the page once.

/** The server closes a revoked or expired credential's WebSockets with this code. */
export const CLOSE_REVOKED = 4401;
/** … and a 3D view of a session no longer shared with this account (a withdrawn grant) with
 * this one: the sign-in holds, that session does not. */
export const CLOSE_WITHDRAWN = 4403;

let me = null;
const listeners = new Set();
const withdrawnListeners = new Set();

export function current() { return me; }
export function setPrincipal(p) { me = p; }
export function isReviewer() { return Boolean(me && me.role === "reviewer"); }
export function isAdmin() { return Boolean(me && me.role === "admin"); }

/** Headers of a change (POST/PUT/PATCH/DELETE) made with the sign-in cookie. */
export function csrfHeaders() { return me && me.csrf ? { "X-CSRF-Token": me.csrf } : {}; }

/** `fn(previousPrincipal, why)` when the sign-in ends by the server's word. */
export function onEnded(fn) { listeners.add(fn); return () => listeners.delete(fn); }

/** The sign-in ended (revoked, expired, signed out elsewhere): once per sign-in. Before any
 * sign-in (the first /api/auth/me, a wrong password) a 401 is no news and ends nothing. */
export function ended(why) {
  if (!me) return;
  const was = me;
  me = null;
  for (const fn of [...listeners]) {
    try { fn(was, why); } catch (e) { console.warn("sign-in ended", e); }
  }
}

/** `fn(reason)` when the server withdraws access to a session this page shows. */
export function onWithdrawn(fn) { withdrawnListeners.add(fn); return () => withdrawnListeners.delete(fn); }

/** A WebSocket's close event: true (and the page told) if access to its session was withdrawn. */
export function closedForWithdrawal(ev) {
  if (!ev || ev.code !== CLOSE_WITHDRAWN) return false;
  for (const fn of [...withdrawnListeners]) {
    try { fn(ev.reason); } catch (e) { console.warn("access withdrawn", e); }
  }
  return true;
}

/** A WebSocket's close event: true (and the sign-in ended) if the server cut it for that. */
export function closedForAuth(ev) {
  if (ev && ev.code === CLOSE_REVOKED) { ended({ code: "socket_closed", message: ev.reason }); return true; }
  return false;
}
