"""Which browser origins may change things here: the configured public origin, else the
address the server listens on — never what a request says about itself.

The ``Host`` header is the client's to write: a page of another site reaching this server
under another name (DNS rebinding, a proxy that forwards any host) would send a matching
``Host`` and ``Origin`` together, so an origin taken from ``Host`` lets any of them through.
The allowed set is fixed at start-up instead: ``GAITDASH_PUBLIC_ORIGIN`` alone when set (the
TLS proxy's origin), otherwise ``http://<bind host>:<port>`` — for a loopback bind with its
equivalents (``localhost``, ``127.0.0.1``, ``[::1]``), since a browser on this machine may
use any of them. A wildcard bind (``0.0.0.0``, ``::``) names no origin: it needs the public
origin (:func:`allowed_origins` refuses it otherwise).
"""

from __future__ import annotations

import ipaddress

__all__ = ["allowed_origins", "origin_ok"]


def _host_form(host: str) -> str:
    """``host`` as it stands in an origin: IPv6 literals in brackets, names lower-case."""
    try:
        ip = ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        return host.lower().rstrip(".")
    return f"[{ip.compressed}]" if ip.version == 6 else ip.compressed


def _loopback_forms(host: str) -> list[str]:
    """The names a browser on this machine may use for a loopback bind ``host``."""
    if host.lower() == "localhost":
        return ["localhost", "127.0.0.1", "[::1]"]  # the resolver may answer either family
    try:
        ip = ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        return [_host_form(host)]
    if not ip.is_loopback:
        return [_host_form(host)]
    return [_host_form(host), "localhost"]


def allowed_origins(host: str, port: int, public_origin: str = "") -> tuple[str, ...]:
    """Every origin accepted, the canonical one (review links, the start-up message) first.

    Raises:
        ValueError: a wildcard bind without a public origin (no origin to compare with).
    """
    if public_origin:
        return (public_origin.rstrip("/").lower(),)
    bare = host.strip("[]")
    if bare in ("0.0.0.0", "::", ""):
        raise ValueError(f"listening on every interface ({host or 'all'}) names no origin "
                         "for the browser's requests to be checked against: set "
                         "GAITDASH_PUBLIC_ORIGIN to the address browsers use (e.g. "
                         f"http://clinic-pc.local:{port}); the server never takes it from a "
                         "request's Host header")
    suffix = "" if port == 80 else f":{port}"
    out = [f"http://{name}{suffix}" for name in _loopback_forms(host)]
    return tuple(dict.fromkeys(out))


def origin_ok(origin: str | None, allowed: tuple[str, ...]) -> bool:
    """Whether a request's ``Origin`` may change things: absent (not a browser: an API
    client, whose bearer token no other site holds) or one of ``allowed``."""
    if origin is None:
        return True
    return origin.strip().lower() in allowed
