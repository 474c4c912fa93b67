"""Which serial ports a live capture may open: the enumerated candidates or the configured one.

Why: the live port is a path the server opens at 115 200 baud and whose bytes it stores as the
session's journal. A path taken from the request (another terminal, ``/etc/passwd``, the
database file, ``/dev/null``) must never be opened. Allowed are only what
:func:`hardware.ports.list_ports` enumerates (USB and serial adapters, their
``/dev/serial/by-id`` names, running device emulators) and the port the server was started
with (``--serial-port``, ``--emulator``). The request's path is compared as given, never
resolved, so a ``..`` or a symlink named by the client is not an allowed port.
"""

from __future__ import annotations

from app.errors import ApiError
from app.settings import Settings
from hardware.ports import PortInfo, list_ports

__all__ = ["allowed_ports", "resolve_port"]


def allowed_ports(settings: Settings) -> list[PortInfo]:
    """The ports a capture may open now: the enumerated candidates and the configured one."""
    return list_ports(extra=[settings.serial_port] if settings.serial_port else [])


def resolve_port(requested: str | None, settings: Settings) -> str:
    """The port to open: ``requested`` if it is an allowed one, else the configured port.

    Raises ApiError 400 (``no_port``: nothing given and nothing configured; ``bad_port``: not
    an allowed port) naming the allowed ports; nothing is opened or stored before this.
    """
    ports = allowed_ports(settings)
    names = {p.device for p in ports} | {a for p in ports for a in p.aliases}
    listed = ", ".join(p.device for p in ports) or "none"
    if not requested:
        if settings.serial_port:
            return settings.serial_port
        raise ApiError(400, "no_port", "no serial port: give one of the allowed ports "
                       f"({listed}), or start the server with --serial-port or --emulator",
                       {"allowed": sorted(names)})
    if requested not in names:
        raise ApiError(400, "bad_port", f"port {requested!r} is not a serial port this server may "
                       f"open; allowed: {listed} (the suit's adapters, running emulators and "
                       "the configured port)", {"allowed": sorted(names)})
    return requested
