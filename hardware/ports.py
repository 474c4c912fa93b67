"""Which serial ports the user can pick: USB adapters, configured paths, running emulators.

Why three sources: pyserial's ``comports()`` scans ``/dev/ttyUSB*``, ``/dev/ttyACM*``, … through
sysfs and never lists a pseudo-terminal, so the device emulator (a pty) would be invisible.
Emulators are found two ways, both documented here and used by :mod:`hardware.emulator`:

* every symlink matching :data:`EMULATOR_GLOB` (``/tmp/gaitdash-emulator*``), the default link
  and its numbered siblings;
* the registry directory :data:`EMULATOR_REGISTRY` (``$GAITDASH_EMULATOR_REGISTRY`` or
  ``/tmp/.gaitdash-emulators``): one small JSON file per running emulator with its link path
  (``--link`` may put the link anywhere) and pid; entries of dead processes are ignored.
"""

from __future__ import annotations

import glob
import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final, Literal

PortKind = Literal["usb", "serial", "configured", "emulator"]

EMULATOR_LINK_DEFAULT: Final = "/tmp/gaitdash-emulator"
EMULATOR_GLOB: Final = "/tmp/gaitdash-emulator*"
_BY_ID_DIR: Final = "/dev/serial/by-id"


def emulator_registry_dir() -> Path:
    """Where running emulators register their link (overridable for tests and sandboxes)."""
    return Path(os.environ.get("GAITDASH_EMULATOR_REGISTRY", "/tmp/.gaitdash-emulators"))


@dataclass(frozen=True)
class PortInfo:
    """One pickable port. ``device`` is the path to open (for an emulator: its stable
    symlink); ``target`` the resolved device node; ``exists`` whether opening could work now;
    ``aliases`` stable udev names (``/dev/serial/by-id/…``) of the same USB device."""

    device: str
    description: str
    kind: PortKind
    exists: bool
    target: str | None = None
    aliases: tuple[str, ...] = ()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _resolve(path: str) -> str | None:
    try:
        return os.path.realpath(path, strict=True)
    except OSError:
        return None


@dataclass(frozen=True)
class RegisteredEmulator:
    link: str
    pid: int
    mode: str


def registered_emulators() -> list[RegisteredEmulator]:
    """Emulators in the registry whose process is alive (entries of dead ones are ignored)."""
    reg = emulator_registry_dir()
    try:
        entries = sorted(reg.iterdir())
    except OSError:
        return []
    out = []
    for entry in entries:
        if entry.suffix != ".json":
            continue
        try:
            d = json.loads(entry.read_text(encoding="utf-8"))
            item = RegisteredEmulator(str(d["link"]), int(d["pid"]), str(d.get("mode", "?")))
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if _pid_alive(item.pid):
            out.append(item)
    return out


def _emulator_ports() -> Iterator[PortInfo]:
    seen: set[str] = set()
    for em in registered_emulators():
        link, desc = em.link, f"gaitdash emulator (pid {em.pid}, {em.mode} mode)"
        if link in seen:
            continue
        seen.add(link)
        target = _resolve(link)
        yield PortInfo(link, desc, "emulator", target is not None, target)
    for link in sorted(glob.glob(EMULATOR_GLOB)):
        if link in seen or not os.path.islink(link):
            continue
        target = _resolve(link)
        yield PortInfo(link, "gaitdash emulator", "emulator", target is not None, target)


def _by_id_aliases() -> dict[str, tuple[str, ...]]:
    out: dict[str, list[str]] = {}
    for link in sorted(glob.glob(os.path.join(_BY_ID_DIR, "*"))):
        target = _resolve(link)
        if target is not None:
            out.setdefault(target, []).append(link)
    return {k: tuple(v) for k, v in out.items()}


def _system_ports() -> Iterator[PortInfo]:
    try:
        from serial.tools.list_ports import comports
    except ImportError:  # pyserial missing: only configured and emulator ports
        return
    aliases = _by_id_aliases()
    for p in sorted(comports(), key=lambda p: p.device):
        is_usb = p.vid is not None or any(s in p.device for s in ("ttyUSB", "ttyACM"))
        desc = p.description if p.description and p.description != "n/a" else p.device
        if p.hwid and p.hwid != "n/a":
            desc = f"{desc} [{p.hwid}]"
        yield PortInfo(p.device, desc, "usb" if is_usb else "serial", os.path.exists(p.device),
                       _resolve(p.device), aliases.get(os.path.realpath(p.device), ()))


def list_ports(extra: Sequence[str] = ()) -> list[PortInfo]:
    """USB/system serial ports, then running emulators, then the configured ``extra`` paths.

    A path listed by an earlier source is not repeated (a configured path that is also an
    emulator link shows up once, as the emulator).
    """
    ports: list[PortInfo] = []
    seen: set[str] = set()
    for info in (*_system_ports(), *_emulator_ports()):
        if info.device not in seen:
            seen.add(info.device)
            ports.append(info)
    for path in extra:
        if path in seen:
            continue
        seen.add(path)
        target = _resolve(path)
        ports.append(PortInfo(path, "configured port", "configured", target is not None, target))
    return ports
