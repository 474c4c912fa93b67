"""viser's client page and the Content-Security-Policy it is served with.

The app's own pages allow no inline script at all. viser's client is one self-contained HTML
file whose only script is an inline bootstrap: it decodes a base-88 payload from a data
attribute, inflates it with a zstd WebAssembly module, then appends the result as one inline
``<style>`` and one inline module ``<script>``; the 3D code starts workers from blob URLs.
Rather than allowing inline script for this page, the policy pins the SHA-256 of exactly those
two scripts — the bootstrap as written and the module it injects, computed here from the
installed, pinned file by the same decoding — so nothing else inline can run there:

    script-src 'sha256-<bootstrap>' 'sha256-<module>' 'wasm-unsafe-eval'; worker-src blob:

Styles stay ``'unsafe-inline'`` (the injected sheet and the UI library's style attributes;
CSS cannot run code). Everything else is this origin (its WebSocket included), ``data:`` and
``blob:`` for images, fonts and the embedded environment map; framing only by this app.
"""

from __future__ import annotations

import base64
import hashlib
import html
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import zstandard

__all__ = ["ViserPage", "viser_page"]

#: the bootstrap's alphabet: 5 characters carry 4 bytes (88**5 > 2**32)
_ALPHABET = ("!#$%()*+,-./0123456789:;=?@ABCDEFGHIJKLMNOPQRSTUVWXYZ[\\]^_"
             "abcdefghijklmnopqrstuvwxyz{|}~")
_VALUE = {c: i for i, c in enumerate(_ALPHABET)}
_BOOTSTRAP = re.compile(r'<script\s+data-p="([^"]*)"\s+data-ss="(\d+)"\s+data-cs="(\d+)"\s*>'
                        r"(.*?)</script>", re.S)


@dataclass(frozen=True)
class ViserPage:
    html: str
    csp: str


def _base88(text: str) -> bytes:
    """The bootstrap's ``de()``: big-endian groups of 5 characters → 4 bytes; a last group
    of r characters → r − 1 bytes."""
    out = bytearray()
    whole = len(text) // 5 * 5
    for i in range(0, whole, 5):
        v = 0
        for ch in text[i:i + 5]:
            v = v * 88 + _VALUE[ch]
        out += v.to_bytes(4, "big")
    if rest := len(text) - whole:
        v = 0
        for ch in text[whole:]:
            v = v * 88 + _VALUE[ch]
        out += v.to_bytes(rest - 1, "big")
    return bytes(out)


def _sha256(data: bytes) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(data).digest()).decode() + "'"


def build_viser_page(page: str) -> ViserPage:
    """The page and its policy; ``ValueError`` if the file is not the single-file client this
    module understands (another viser release: re-check the bootstrap before pinning it)."""
    m = _BOOTSTRAP.search(page)
    if m is None or len(_BOOTSTRAP.findall(page)) != 1 or page.count("<script") != 1:
        raise ValueError("viser's client page no longer has exactly one inline bootstrap "
                         "script with its payload: the CSP hashes cannot be computed")
    payload, style_len, code_len, bootstrap = html.unescape(m[1]), int(m[2]), int(m[3]), m[4]
    inflated = zstandard.ZstdDecompressor().decompress(_base88(payload),
                                                      max_output_size=style_len + code_len)
    if len(inflated) != style_len + code_len:
        raise ValueError("viser's payload did not inflate to its announced size")
    module = inflated[style_len:]
    csp = "; ".join([
        "default-src 'none'",
        f"script-src {_sha256(bootstrap.encode())} {_sha256(module)} 'wasm-unsafe-eval'",
        "worker-src blob:",
        "style-src 'self' 'unsafe-inline'",
        "img-src 'self' data: blob:",
        "font-src 'self' data:",
        "connect-src 'self' data: blob:",
        "frame-ancestors 'self'",
        "base-uri 'none'",
        "form-action 'none'",
    ])
    return ViserPage(page, csp)


@lru_cache(maxsize=1)
def viser_page() -> ViserPage:
    """From the installed package, computed once (at start-up: ``app.main`` asks for it)."""
    import viser

    return build_viser_page((Path(viser.__file__).parent / "client" / "build" /
                             "index.html").read_text())
