"""A session export's members share one uncompressed budget
(``app.importers.limits.MAX_SESSION_UNCOMPRESSED_BYTES``): checked from the central directory
before a byte is inflated, and counted again while reading.

Tried: the attack's bomb — a real export (3 MB of a synthetic walk) whose manifest also lists
three 1 GiB members of zeros with their true checksums, 4.8 MB on disk, each member under the
old per-member limit: it was imported (4.6 GiB of memory, 26 s in the import worker) and is
now refused in well under a second, holding next to nothing; the same bomb uploaded to a real
server: 422, nothing stored; and a central directory that lies (says 1 KiB, inflates to 1 GiB):
refused as corrupt without inflating past what it declared — Python's zipfile stops there, the
importer's own count would stop at the budget.
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
import time
import tracemalloc
import zipfile
import zlib
from functools import cache
from pathlib import Path

import pytest
from _server import ServerProcess

from app.importers import ImportFormatError
from app.importers.limits import MAX_SESSION_UNCOMPRESSED_BYTES
from app.importers.session_format import MANIFEST, export_session, import_session
from fusion import synthetic

GIB = 1 << 30


@cache
def _zeros_deflated(size: int) -> tuple[bytes, int, str]:
    """``size`` zero bytes as a raw deflate stream, with their CRC-32 and SHA-256."""
    chunk = b"\0" * (1 << 24)
    comp, crc, sha = zlib.compressobj(6, zlib.DEFLATED, -15), 0, hashlib.sha256()
    out = []
    for _ in range(size // len(chunk)):
        out.append(comp.compress(chunk))
        crc = zlib.crc32(chunk, crc)
        sha.update(chunk)
    out.append(comp.flush())
    return b"".join(out), crc, sha.hexdigest()


def _zip(members: list[tuple[str, bytes, int, int, int]]) -> bytes:
    """A zip written by hand: (name, deflated data, crc, size it declares, method) each —
    so a member can be listed at the size it really inflates to, or at a lie."""
    out, central = io.BytesIO(), io.BytesIO()
    for name, data, crc, size, method in members:
        offset, raw = out.tell(), name.encode()
        head = struct.pack("<HHHHHIIIHH", 20, 0, method, 0, 0, crc, len(data), size,
                           len(raw), 0)
        out.write(b"PK\x03\x04" + head + raw + data)
        central.write(b"PK\x01\x02" + struct.pack("<H", 20) + head + struct.pack(
            "<HHHII", 0, 0, 0, 0, offset) + raw)
    cd = central.getvalue()
    end = b"PK\x05\x06" + struct.pack("<HHHHIIH", 0, 0, len(members), len(members), len(cd),
                                      out.tell(), 0)
    return out.getvalue() + cd + end


def _deflate(data: bytes) -> bytes:
    comp = zlib.compressobj(6, zlib.DEFLATED, -15)
    return comp.compress(data) + comp.flush()


@cache
def _bomb(lie: bool = False) -> bytes:
    """A real export plus three members of 1 GiB of zeros the manifest lists with their true
    checksums (``lie``: one such member whose directory entry says 1 KiB)."""
    rec = synthetic.walk(seed=0, profile="clean").recording
    real = zipfile.ZipFile(io.BytesIO(export_session(rec, {"source": "test"})))
    manifest = json.loads(real.read(MANIFEST))
    npz = real.read("recording.npz")
    data, crc, sha = _zeros_deflated(GIB)
    names = ["extra.bin"] if lie else [f"extra{k}.bin" for k in range(3)]
    for name in names:
        manifest["members"][name] = {"sha256": sha, "size": GIB}
    text = json.dumps(manifest).encode()
    members = [(MANIFEST, _deflate(text), zlib.crc32(text), len(text), 8),
               ("recording.npz", _deflate(npz), zlib.crc32(npz), len(npz), 8)]
    members += [(name, data, crc, 1024 if lie else GIB, 8) for name in names]
    return _zip(members)


def _import_measured(blob: bytes) -> tuple[ImportFormatError, float, float]:
    """The import's error, its seconds and the peak of Python's allocations (MiB)."""
    tracemalloc.start()
    t0 = time.monotonic()
    try:
        with pytest.raises(ImportFormatError) as err:
            import_session(blob, filename="bomb.gaitdash.zip")
        return err.value, time.monotonic() - t0, tracemalloc.get_traced_memory()[1] / (1 << 20)
    finally:
        tracemalloc.stop()


def test_three_members_of_a_gib_each_are_refused_before_any_is_inflated() -> None:
    blob = _bomb()
    assert len(blob) < 5_000_000 and 3 * GIB > MAX_SESSION_UNCOMPRESSED_BYTES > GIB
    err, seconds, peak_mib = _import_measured(blob)
    assert "uncompressed" in err.reason and str(MAX_SESSION_UNCOMPRESSED_BYTES) in err.reason
    assert err.file == "bomb.gaitdash.zip"
    assert seconds < 1.0 and peak_mib < 64, (seconds, peak_mib)


def test_a_directory_that_lies_about_a_size_inflates_no_further() -> None:
    err, _, peak_mib = _import_measured(_bomb(lie=True))
    assert "extra.bin" in err.reason
    assert peak_mib < 64, peak_mib


def test_the_bomb_uploaded_to_the_server_is_refused_and_nothing_stored(tmp_path: Path) -> None:
    with ServerProcess(tmp_path / "data") as srv, srv.client() as c:
        t0 = time.monotonic()
        r = c.post("/api/sessions", files=[("file", ("bomb.gaitdash.zip",
                                                     io.BytesIO(_bomb())))])
        assert r.status_code == 422, r.text
        assert time.monotonic() - t0 < 10
        assert "uncompressed" in r.json()["error"]["message"]
        assert c.get("/api/sessions").json() == []
        assert not any((srv.data_dir / "artifacts").rglob("*.*"))
