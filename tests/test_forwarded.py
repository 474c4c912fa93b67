"""Who the client is: the connection's peer, unless that peer is a configured proxy
(``GAITDASH_TRUSTED_PROXIES``, none by default) — one rule (``app.forwarded``) the sign-in
throttle and the audit log both use.

Tried, on a real server: failed sign-ins, each under a new user name and a new forged
``X-Forwarded-For`` — once the forged addresses were trusted from anyone (the server listened
through uvicorn's proxy headers), so the per-address limit never fired and the audit log wrote
the forged address; now, with no proxy configured, the limit fires at its count and the log
names the real peer. With the test client's address configured as the proxy, the forwarded
client is used for both — its rightmost address that is not a proxy, so a client cannot slip
its own "forwarded" address in front of the proxy's.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import httpx
import pytest
from _server import GAITDASH, ServerProcess

from app.forwarded import client_address_of, parse_networks

FAILURES = "2/600"  # per user name; per address four times that: 8


def _audit_addresses(srv: ServerProcess) -> list[str]:
    done = subprocess.run([str(GAITDASH), "data", "audit", "--data-dir", str(srv.data_dir),
                           "--limit", "0"], capture_output=True, text=True, timeout=60,
                          check=True)
    return [w.removeprefix("from=") for line in done.stdout.splitlines() for w in line.split()
            if w.startswith("from=")]


def _fail(srv: ServerProcess, k: int, forwarded: str) -> int:
    r = httpx.post(f"{srv.url}/api/auth/tokens", headers={"X-Forwarded-For": forwarded},
                   json={"username": f"nobody{k}", "password": "wrong-password"})
    return r.status_code


def test_a_forged_forwarded_address_changes_nothing_without_a_proxy(tmp_path: Path) -> None:
    with ServerProcess(tmp_path / "data", env={"GAITDASH_LOGIN_FAILURES": FAILURES}) as srv:
        statuses = [_fail(srv, k, f"203.0.113.{k}") for k in range(10)]
        assert statuses == [401] * 8 + [429] * 2, statuses
        addresses = _audit_addresses(srv)
        assert addresses and set(addresses) == {"127.0.0.1"}, addresses


def test_behind_a_configured_proxy_the_forwarded_client_counts(tmp_path: Path) -> None:
    env = {"GAITDASH_LOGIN_FAILURES": FAILURES, "GAITDASH_TRUSTED_PROXIES": "127.0.0.1/32"}
    with ServerProcess(tmp_path / "data", env=env) as srv:
        # ten clients behind the proxy, one failure each: nobody reaches the limit
        assert [_fail(srv, k, f"203.0.113.{k}") for k in range(10)] == [401] * 10
        # one client, its own "forwarded" address in front: still counted as itself
        statuses = [_fail(srv, 100 + k, f"198.51.100.{k}, 192.0.2.7") for k in range(9)]
        assert statuses == [401] * 8 + [429], statuses
        addresses = _audit_addresses(srv)
        assert {f"203.0.113.{k}" for k in range(10)} <= set(addresses)
        assert "192.0.2.7" in addresses
        assert not any(a.startswith("198.51.100.") for a in addresses)


@pytest.mark.parametrize(("peer", "header", "trusted", "want"), [
    ("10.0.0.5", "1.2.3.4", "", "10.0.0.5"),  # no proxy configured: the peer
    ("10.0.0.5", "1.2.3.4", "10.0.0.0/8", "1.2.3.4"),
    ("10.0.0.5", "6.6.6.6, 1.2.3.4", "10.0.0.0/8", "1.2.3.4"),  # rightmost untrusted
    ("10.0.0.5", "1.2.3.4, 10.0.0.9", "10.0.0.0/8", "1.2.3.4"),  # two proxies
    ("10.0.0.5", "", "10.0.0.0/8", "10.0.0.5"),  # a proxy that forwards nothing
    ("10.0.0.5", "not-an-address", "10.0.0.0/8", "10.0.0.5"),
    ("192.0.2.1", "1.2.3.4", "10.0.0.0/8", "192.0.2.1"),  # not from the proxy
    ("::1", "2001:db8::1", "::1", "2001:db8::1"),
])
def test_the_rule(peer: str, header: str, trusted: str, want: str) -> None:
    assert client_address_of(peer, header, parse_networks(trusted)) == want


def test_a_bad_proxy_setting_is_refused() -> None:
    with pytest.raises(ValueError, match="GAITDASH_TRUSTED_PROXIES"):
        parse_networks("10.0.0.0/8, gateway")
