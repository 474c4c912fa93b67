"""Who the client is: the connection's peer — unless that peer is a proxy this server was told
to trust (``GAITDASH_TRUSTED_PROXIES``: addresses or networks, none by default), whose
``X-Forwarded-For`` then names the client.

One rule for everything that needs an address (the sign-in throttle, the audit log), so they
cannot disagree. Trusted from anyone, the header let a client pick a new address for every
guess (the per-address limit never fired) and write a forged address into the audit log.
From a trusted proxy the client is the rightmost address that is not itself a proxy: what a
client writes into the header arrives *in front of* what its proxy appends, so only the
addresses the trusted proxies added are believed.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Sequence
from typing import Any

__all__ = ["Networks", "client_address", "client_address_of", "parse_networks"]

Networks = tuple[ipaddress.IPv4Network | ipaddress.IPv6Network, ...]


def parse_networks(text: str) -> Networks:
    """``"127.0.0.1, 10.0.0.0/8"`` → networks; ``ValueError`` naming the setting otherwise."""
    out = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            out.append(ipaddress.ip_network(part, strict=False))
        except ValueError as e:
            raise ValueError(f"GAITDASH_TRUSTED_PROXIES: {part!r} is no address or network "
                             "(e.g. 127.0.0.1 or 10.0.0.0/8)") from e
    return tuple(out)


def _ip(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(text.strip())
    except ValueError:
        return None


def _trusted(address: str, proxies: Networks) -> bool:
    ip = _ip(address)
    return ip is not None and any(ip in net for net in proxies)


def client_address_of(peer: str | None, forwarded_for: str | Sequence[str] | None,
                      proxies: Networks) -> str | None:
    """The client's address from the connection's ``peer`` and its ``X-Forwarded-For``
    header(s), trusting the header only from ``proxies``."""
    if peer is None or not proxies or not _trusted(peer, proxies) or not forwarded_for:
        return peer
    values = [forwarded_for] if isinstance(forwarded_for, str) else list(forwarded_for)
    hops = [h.strip() for v in values for h in v.split(",") if h.strip()]
    for hop in reversed(hops):
        if _ip(hop) is None:  # garbage where an address should be: believe nothing further
            return peer
        if not _trusted(hop, proxies):
            return str(_ip(hop))
    return peer


def client_address(request: Any, proxies: Networks) -> str | None:
    """:func:`client_address_of` for a Starlette request or WebSocket."""
    peer = request.client.host if request.client else None
    return client_address_of(peer, request.headers.getlist("x-forwarded-for"), proxies)
