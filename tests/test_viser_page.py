"""The 3D page's Content-Security-Policy pins viser's two scripts by hash, computed from the
installed file by the bootstrap's own decoding; anything else inline is refused, and a client
whose shape this server does not understand stops the server at start-up (not a silent,
wide-open policy)."""

from __future__ import annotations

import base64
import hashlib
import re

import pytest

from app.viser_page import build_viser_page, viser_page


def test_the_policy_pins_exactly_the_bootstrap_and_the_module_it_injects() -> None:
    page = viser_page()
    script_src = next(d for d in page.csp.split("; ") if d.startswith("script-src"))
    hashes = re.findall(r"'sha256-([^']+)'", script_src)
    assert len(hashes) == 2 and "'unsafe-inline'" not in script_src  # styles only
    assert "'unsafe-eval'" not in page.csp and "'wasm-unsafe-eval'" in script_src
    bootstrap = re.search(r"<script[^>]*>(.*?)</script>", page.html, re.S)
    assert bootstrap is not None
    assert base64.b64encode(hashlib.sha256(bootstrap[1].encode()).digest()).decode() == \
        hashes[0]
    assert "frame-ancestors 'self'" in page.csp and "default-src 'none'" in page.csp


def test_a_client_of_another_shape_is_refused() -> None:
    good = viser_page().html
    with pytest.raises(ValueError, match="exactly one inline bootstrap"):
        build_viser_page(good.replace("</head>", "<script>alert(1)</script></head>", 1))
    with pytest.raises(ValueError, match="exactly one inline bootstrap"):
        build_viser_page("<html><script>x()</script></html>")
    tampered = re.sub(r'data-ss="\d+"', 'data-ss="12"', good, count=1)
    with pytest.raises(ValueError, match="announced size"):
        build_viser_page(tampered)
