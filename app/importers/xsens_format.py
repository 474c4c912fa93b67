"""An Xsens upload (one MT Manager ``.txt`` per sensor, optional OpenSense mapping) → one
:class:`~fusion.recording.Recording` of the suit's segments.

Why an adapter: :func:`app.importers.xsens.load_xsens_recording` already aligns several exports
on PacketCounter; an upload adds what it lacks — the files arrive under temporary names, and
which sensor sat on which segment comes from ``myIMUMappings.xml`` (OpenSense's
``XsensDataReaderSettings``: device id → ``pelvis_imu``, ``femur_r_imu`` …) or from an explicit
mapping (device id → segment, module id ``M1``…``M7``, OpenSim name, or ``"ignore"``: leave
that sensor's files out). The explicit mapping is checked first (:func:`check_mapping`): two
sensors on one segment are a :class:`MappingError` before any file is read.

A sensor's device id is the file name's ``_<8 hex digits>`` suffix (MT Manager's naming) or
the header's ``DeviceId``. OpenSim names of bodies the suit does not have (``torso_imu``) are
skipped with a warning; an explicit mapping to an unknown segment is an error. Modules get the
suit's ids (``M1`` … ``M7`` by segment); device ids stay in the metadata. Errors name the
uploaded file, never the temporary path.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Final

from app.importers.errors import ImportFormatError, MappingError, to_jsonable
from app.importers.limits import MAX_XSENS_FILES
from app.importers.xsens import load_xsens_recording, read_opensense_mappings
from fusion.conventions import MODULE_SEGMENTS, SEGMENT_MODULES, SEGMENTS
from fusion.recording import Recording

__all__ = ["IGNORE", "OPENSIM_SEGMENTS", "check_mapping", "import_xsens_upload",
           "resolve_segment"]

#: OpenSense model frame names → the suit's segments.
OPENSIM_SEGMENTS: Final[dict[str, str]] = {
    "pelvis_imu": "pelvis",
    "femur_l_imu": "left_thigh",
    "tibia_l_imu": "left_shank",
    "calcn_l_imu": "left_foot",
    "femur_r_imu": "right_thigh",
    "tibia_r_imu": "right_shank",
    "calcn_r_imu": "right_foot",
}
#: the mapping target that leaves a sensor's files out of the recording
IGNORE: Final = "ignore"
_DEVICE_SUFFIX = re.compile(r"_([0-9A-Fa-f]{8})$")
_HEADER_DEVICE = re.compile(rb"^//\s*Device\s*ID\s*:\s*([0-9A-Fa-f]{8})", re.IGNORECASE | re.M)


def resolve_segment(target: str) -> str | None:
    """A segment name, module id or OpenSim frame name → the suit's segment (None if none)."""
    t = target.strip()
    if t in SEGMENTS:
        return t
    if t.upper() in MODULE_SEGMENTS:
        return MODULE_SEGMENTS[t.upper()]
    return OPENSIM_SEGMENTS.get(t.lower())


def _norm_device(device: str) -> str:
    return device.strip().lstrip("_").upper()


def _device_id(path: Path, name: str) -> str | None:
    m = _DEVICE_SUFFIX.search(Path(name).stem)
    if m:
        return m.group(1).upper()
    with open(path, "rb") as f:
        head = f.read(4096)
    h = _HEADER_DEVICE.search(head)
    return h.group(1).decode().upper() if h else None


def _safe_names(names: Sequence[str]) -> list[str]:
    out = []
    for k, n in enumerate(names):
        base = Path(n.replace("\\", "/")).name
        out.append(base if base not in ("", ".", "..") else f"file{k + 1}.txt")
    dupes = sorted({n for n in out if out.count(n) > 1})
    if dupes:
        raise ImportFormatError("two uploaded files share a name", path=dupes[0])
    return out


def check_mapping(mapping: Mapping[str, str], *, label: str = "<mapping>"
                  ) -> dict[str, str | None]:
    """An explicit mapping (device id → segment, module id, OpenSim name or ``"ignore"``) as
    device id → segment (None: left out).

    Raises:
        MappingError: not an object of strings, a target that is none of those, or two
            devices on one segment — before any file is read, so nothing is stored.
    """
    if not (isinstance(mapping, Mapping) and all(isinstance(k, str) and isinstance(v, str)
                                                 for k, v in mapping.items())):
        raise MappingError("mapping must map device ids to segment names (strings)",
                           path=label)
    out: dict[str, str | None] = {}
    for dev, target in mapping.items():
        device = _norm_device(dev)
        if not device:
            raise MappingError("an empty device id", path=label)
        if target.strip().lower() == IGNORE:
            out[device] = None
            continue
        seg = resolve_segment(target)
        if seg is None:
            raise MappingError(f"{device} → {target!r} is not a segment, module id or "
                               f"OpenSim frame name ({', '.join(SEGMENTS)}, or {IGNORE!r} to "
                               "leave the sensor out)", path=label)
        out[device] = seg
    _refuse_shared_segments({d: (s, "mapping") for d, s in out.items() if s is not None},
                            label)
    return out


def _refuse_shared_segments(placed: Mapping[str, tuple[str, str]], label: str) -> None:
    """MappingError naming every segment that two or more devices were put on."""
    by_segment: dict[str, list[str]] = {}
    for dev, (seg, origin) in placed.items():
        by_segment.setdefault(seg, []).append(f"{dev} ({origin})" if origin != "mapping"
                                              else dev)
    shared = [f"{seg.replace('_', ' ')}: {' and '.join(devs)}"
              for seg, devs in by_segment.items() if len(devs) > 1]
    if shared:
        raise MappingError("two sensors on one segment — " + "; ".join(shared)
                           + ": each segment takes one sensor (leave the others out)",
                           path=label)


def import_xsens_upload(paths: Sequence[str | Path], names: Sequence[str],
                        mapping: Mapping[str, str] | None = None, *,
                        segment: str | None = None, rate_hz: float | None = None,
                        earth_frame: str = "auto") -> Recording:
    """Several Xsens exports (plus an optional ``myIMUMappings.xml``) as one recording.

    Args:
        paths: the uploaded files on disk (any names).
        names: their original file names, in the same order.
        mapping: device id → segment / module id / OpenSim name, or ``"ignore"`` to leave
            that sensor's files out; overrides the XML's entries.
        segment: for a single export without any mapping, the segment it was worn on.
        rate_hz: for exports whose header does not state the rate (MT Manager 2019+).
        earth_frame: as :func:`app.importers.xsens.read_xsens`.

    The import report lists ``sensors`` (segment → device id, file, module), ``ignored``
    (file, device id and why) and ``mapping`` (every device with a file → its segment or
    ``"ignore"``: what a later upload of the same sensors is offered).

    Raises:
        MappingError: an unknown target, two sensors on one segment, nothing left to import.
        ImportFormatError: a file fails to import (named by its upload name), no mapping at
            all, a sensor without a device id, two files for one sensor.
    """
    if len(paths) != len(names):
        raise ValueError("paths and names differ in length")
    label = ", ".join(names) or "<xsens>"
    if not paths:
        raise ImportFormatError("no files", path=label)
    if len(paths) > MAX_XSENS_FILES:
        raise ImportFormatError(f"{len(paths)} files, more than {MAX_XSENS_FILES}", path=label)
    explicit = check_mapping(mapping, label=label) if mapping is not None else {}
    if segment is not None and not isinstance(segment, str):
        raise ImportFormatError("segment must be a segment name", path=label)
    safe = _safe_names(names)
    warnings: list[str] = []
    xml_mapping: dict[str, str] = {}
    prefix = ""
    exports: dict[str, list[tuple[Path, str]]] = {}
    for p, name in zip(paths, safe, strict=True):
        p = Path(p)
        if name.lower().endswith(".xml"):
            try:
                px, m = read_opensense_mappings(p)
            except ImportFormatError as exc:
                raise exc.renamed(name) from exc
            prefix = prefix or px
            xml_mapping.update({_norm_device(k): v for k, v in m.items()})
            continue
        device = _device_id(p, name)
        if device is None:
            raise ImportFormatError("no device id: MT Manager names exports "
                                    "<trial>_<DEVICEID>.txt (8 hex digits), and the header "
                                    "has no DeviceId line", path=name)
        exports.setdefault(device, []).append((p, name))
    if not exports:
        raise ImportFormatError("no Xsens .txt exports among the files", path=label)
    # device → (segment or None, where it came from, the target as given)
    targets: dict[str, tuple[str | None, str, str]] = {}
    for dev, target in xml_mapping.items():
        targets[dev] = (resolve_segment(target), "myIMUMappings.xml", target)
    for dev, seg in explicit.items():
        targets[dev] = (seg, "mapping", seg or IGNORE)
    if segment is not None and not targets and len(exports) == 1:
        seg = resolve_segment(segment)
        if seg is None:
            raise MappingError(f"segment {segment!r} is not a segment, module id or OpenSim "
                               f"frame name ({', '.join(SEGMENTS)})", path=label)
        targets[next(iter(exports))] = (seg, "mapping", segment)
    if not targets:
        raise ImportFormatError("no sensor → segment mapping: upload myIMUMappings.xml "
                                "(OpenSense) with the .txt files, or give a mapping from device "
                                f"id to segment ({', '.join(SEGMENTS)})", path=label)

    files: dict[str, Path] = {}
    display: dict[str, str] = {}
    devices: dict[str, str] = {}
    ignored: list[dict[str, str]] = []
    placed: dict[str, tuple[str, str]] = {}
    for dev, (seg, origin, target) in targets.items():
        candidates = exports.get(dev, [])
        if len(candidates) > 1 and prefix:
            candidates = [c for c in candidates if c[1].startswith(prefix + "_")] or candidates
        if seg is None:
            why = "left out" if origin == "mapping" else \
                f"{target} in {origin}: not a segment of the suit"
            if origin != "mapping":
                warnings.append(f"sensor {dev} ({target}) is not on a segment of the suit: "
                                "skipped")
            ignored += [{"file": n, "device_id": dev, "reason": why} for _, n in candidates]
            continue
        if not candidates:
            warnings.append(f"sensor {dev} ({target}) has no file among the upload: skipped")
            continue
        if len(candidates) > 1:
            raise ImportFormatError(f"two files for sensor {dev}: "
                                    f"{', '.join(c[1] for c in candidates)}", path=label)
        placed[dev] = (seg, origin)
        files[seg], display[seg] = candidates[0]
        devices[seg] = dev
    _refuse_shared_segments(placed, label)
    unmapped = sorted(n for dev, lst in exports.items() if dev not in targets for _, n in lst)
    if unmapped:
        warnings.append(f"files of unmapped sensors ignored: {', '.join(unmapped)}")
        ignored += [{"file": n, "device_id": dev, "reason": "no segment given"}
                    for dev, lst in exports.items() if dev not in targets for _, n in lst]
    if not files:
        raise MappingError("no uploaded sensor maps to a segment of the suit", path=label)

    with tempfile.TemporaryDirectory(prefix="gaitdash-xsens-") as tmp:
        staged: dict[str, Path] = {}
        names_by_path: dict[str, str] = {}
        for seg, p in sorted(files.items(), key=lambda kv: SEGMENTS.index(kv[0])):
            link = Path(tmp) / display[seg]
            try:
                os.symlink(Path(p).resolve(), link)
            except OSError:
                shutil.copyfile(p, link)
            staged[seg] = link
            names_by_path[str(link)] = display[seg]
        try:
            rec = load_xsens_recording(staged, rate_hz=rate_hz, earth_frame=earth_frame,
                                       modules={s: SEGMENT_MODULES[s] for s in staged})
        except ImportFormatError as exc:
            raise exc.renamed(names_by_path.get(exc.path or "", label)) from exc
        except ValueError as exc:
            raise ImportFormatError(str(exc), path=label) from exc
    for seg, m in rec.metadata.get("modules", {}).items():
        warnings.extend(f"{display[seg]}: {note}" for note in m.get("notes", ()))
    applied = {dev: IGNORE for dev in exports}
    applied.update({dev: seg for seg, dev in devices.items()})
    report = to_jsonable({
        "files": [display[s] for s in files],
        "format": "xsens",
        "sensors": {s: {"device_id": devices[s], "file": display[s], "module":
                        SEGMENT_MODULES[s]} for s in files},
        "ignored": sorted(ignored, key=lambda x: x["file"]),
        "mapping": dict(sorted(applied.items())),
        "mapping_source": "xml+argument" if xml_mapping and explicit else
        ("xml" if xml_mapping else "argument"),
        "trial_prefix": prefix or None,
        "samples": rec.metadata.get("samples"),
        "missing_in_common_span": {s: m.get("missing_in_common_span") for s, m in
                                   rec.metadata.get("modules", {}).items()},
        "warnings": warnings,
    })
    return dataclasses.replace(rec, metadata={**rec.metadata, "import_report": report})
