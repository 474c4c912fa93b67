"""What an Xsens file set is, before anything is uploaded for good: each sensor's device id,
its files and signals, and the segment to offer it for.

Why the server inspects (and not the page): the device id (file-name suffix or header
``DeviceId``), the OpenSense XML and the OpenSim / module names are read by the same code the
import uses (:mod:`.xsens_format`), so the page's selectors can never disagree with what the
import will do; and the account's remembered placements live on the server anyway. The page
sends only the head of each export (the header and the column line: 16 KB) and the XML, so
inspecting costs milliseconds, and nothing is stored.

Offers, per device, first found wins, and never one segment twice: (a) an OpenSense
``myIMUMappings.xml`` in the set, (b) the segment the device got in this account's previous
Xsens upload (``remembered``, newest first), (c) a module id of the suit (``M1`` … ``M7``)
named in the file name.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

from app.importers.errors import ImportFormatError
from app.importers.registry import detect_format
from app.importers.xsens import _parse_header_lines, _rate_from_header, read_opensense_mappings
from app.importers.xsens_format import (
    IGNORE,
    _device_id,
    _norm_device,
    _safe_names,
    resolve_segment,
)
from fusion.conventions import MODULE_SEGMENTS, SEGMENTS

__all__ = ["HEAD_BYTES", "SOURCES", "inspect_xsens_set"]

#: bytes of each export the inspection reads (and the page sends): header + column line
HEAD_BYTES: Final = 16 * 1024
#: where an offered segment came from, in order of precedence
SOURCES: Final = ("myIMUMappings.xml", "previous upload", "file name")
_MODULE_TOKEN = re.compile(r"(?<![A-Za-z0-9])M([1-7])(?![0-9])")
_SIGNALS: Final = (("acc", ("Acc_X",)), ("gyr", ("Gyr_X",)), ("mag", ("Mag_X",)),
                   ("orientation", ("Quat_q0", "Mat[1][1]", "Roll")))


def _head(path: Path) -> bytes:
    with open(path, "rb") as f:
        return f.read(HEAD_BYTES)


def _columns(text: str) -> list[str]:
    for line in text.replace("\r", "\n").split("\n"):
        s = line.strip()
        if s and not s.startswith("//"):
            for d in ("\t", ";", ","):
                if d in s:
                    return [c.strip() for c in s.split(d)]
            return s.split()
    return []


def _module_in_name(name: str) -> str | None:
    stem = re.sub(r"_[0-9A-Fa-f]{8}$", "", Path(name).stem)
    found = {MODULE_SEGMENTS[f"M{m}"] for m in _MODULE_TOKEN.findall(stem)}
    return found.pop() if len(found) == 1 else None


def inspect_xsens_set(paths: Sequence[str | Path], names: Sequence[str],
                      remembered: Mapping[str, str | None] | None = None) -> dict[str, Any]:
    """The devices of an upload and the segment offered for each (JSON-able).

    ``{"xsens": False, "reason": …}`` when the set is not Xsens exports (the page then
    uploads it as it is). Otherwise ``devices``: one entry per device id with its ``files``,
    ``signals`` (acc, gyr, mag, orientation), ``rate_hz`` (when the header states it),
    ``segment`` (a segment, ``"ignore"`` or None: nothing to offer) and its ``source``;
    ``mapping_files``: the OpenSense XMLs; ``segments``: the choices.

    Raises:
        ImportFormatError: an export without a device id, an unreadable XML.
    """
    if len(paths) != len(names):
        raise ValueError("paths and names differ in length")
    safe = _safe_names(names)
    xml: dict[str, str] = {}
    xml_files: list[str] = []
    devices: dict[str, dict[str, Any]] = {}
    for p, name in zip(paths, safe, strict=True):
        p = Path(p)
        if name.lower().endswith(".xml"):
            try:
                _, m = read_opensense_mappings(p)
            except ImportFormatError as exc:
                raise exc.renamed(name) from exc
            xml.update({_norm_device(k): v for k, v in m.items()})
            xml_files.append(name)
            continue
        head = _head(p)
        try:
            fmt = detect_format(name, head)
        except ImportFormatError:
            fmt = "unknown"
        if fmt != "xsens":
            return {"xsens": False, "reason": f"{name} is not an Xsens export ({fmt})"}
        device = _device_id(p, name)
        if device is None:
            raise ImportFormatError("no device id: MT Manager names exports "
                                    "<trial>_<DEVICEID>.txt (8 hex digits), and the header "
                                    "has no DeviceId line", path=name)
        text = head.decode("utf-8", errors="replace")
        cols = set(_columns(text))
        header = _parse_header_lines([x for x in text.splitlines()
                                      if x.lstrip().startswith("//")])
        entry = devices.setdefault(device, {"device_id": device, "files": [],
                                            "signals": [], "rate_hz": None})
        entry["files"].append(name)
        entry["signals"] = sorted({*entry["signals"], *(
            sig for sig, markers in _SIGNALS if any(c in cols for c in markers))})
        entry["rate_hz"] = entry["rate_hz"] or _rate_from_header(header)
    if not devices:
        return {"xsens": False, "reason": "no Xsens .txt exports among the files"}

    offers: dict[str, tuple[str | None, str]] = {}
    taken: set[str] = set()

    def offer(dev: str, seg: str | None, source: str) -> None:
        if dev in offers or (seg is not None and seg in taken):
            return
        offers[dev] = (seg, source)
        if seg is not None:
            taken.add(seg)

    for dev in devices:
        if dev in xml:
            offer(dev, resolve_segment(xml[dev]), SOURCES[0])
    for dev, seg in (remembered or {}).items():  # newest first: the newest wins a segment
        if dev in devices:
            offer(dev, seg, SOURCES[1])
    for dev, entry in devices.items():
        seg = next((s for s in map(_module_in_name, entry["files"]) if s), None)
        if seg is not None:
            offer(dev, seg, SOURCES[2])
    out = []
    for dev in sorted(devices):
        seg, source = offers.get(dev, (None, None))
        entry = dict(devices[dev])
        entry["segment"] = (IGNORE if seg is None else seg) if source else None
        entry["source"] = source
        if dev in xml:
            entry["name_in_model"] = xml[dev]
        out.append(entry)
    return {"xsens": True, "devices": out, "mapping_files": xml_files,
            "segments": list(SEGMENTS)}
