"""Finding 4 of issue 15: a live capture opens only an allowed serial port.

Before, ``POST /api/live/start {"port": …}`` opened any path the client named — another
terminal (what was typed there went into the capture), ``/etc/passwd``, the database file,
``/dev/null`` — and answered 201 with a session. Now only the enumerated candidates
(``hardware.ports``) and the configured port are opened; anything else is a 400 naming the
allowed ports, and nothing is opened or stored.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from _server import ServerProcess

from app.errors import ApiError
from app.live_ports import resolve_port
from app.settings import Settings


def test_only_the_configured_or_enumerated_ports_resolve(tmp_path: Path) -> None:
    configured = str(tmp_path / "suit.tty")
    settings = Settings(data_dir=tmp_path / "data", serial_port=configured)
    assert resolve_port(None, settings) == configured
    assert resolve_port(configured, settings) == configured
    for path in ("/dev/null", "/etc/passwd", str(tmp_path / "data" / "gaitdash.db"),
                 str(tmp_path / "x" / ".." / "suit.tty")):  # the same file, not the same name
        with pytest.raises(ApiError) as refused:
            resolve_port(path, settings)
        assert refused.value.status == 400 and refused.value.code == "bad_port"
        assert configured in refused.value.message
        assert configured in (refused.value.detail or {})["allowed"]
    with pytest.raises(ApiError) as none:
        resolve_port(None, Settings(data_dir=tmp_path / "data"))
    assert none.value.code == "no_port"


def test_a_client_named_path_is_refused_and_nothing_is_stored(tmp_path: Path) -> None:
    master, slave = os.openpty()  # another terminal of the server's user
    try:
        os.write(master, b"what someone types in another terminal\n")
        terminal = os.ttyname(slave)
        with ServerProcess(tmp_path / "data", args=["--emulator"]) as srv, srv.client() as c:
            configured = str(srv.data_dir / "emulator.tty")
            database = str(srv.data_dir / "gaitdash.db")
            for path in (terminal, "/etc/passwd", database, "/dev/null"):
                r = c.post("/api/live/start", json={"port": path})
                assert r.status_code == 400, (path, r.text)
                err = r.json()["error"]
                assert err["code"] == "bad_port" and configured in err["message"], err
            assert c.post("/api/live/start", json={"xbee_mode": "bogus"}).status_code == 422
            assert c.get("/api/sessions").json() == []
            assert c.get("/api/live/status").json()["active"] is False
            assert not [p for p in (srv.data_dir / "artifacts").glob("*") if p.is_dir()]
            ports = c.get("/api/live/ports")  # what the page offers
            assert ports.status_code == 200, ports.text
            assert [p["device"] for p in ports.json() if p["configured"]] == [configured]
            ok = c.post("/api/live/start", json={"port": configured})  # the allowed one
            assert ok.status_code == 201, ok.text
            assert c.post("/api/live/stop").status_code == 200
    finally:
        os.close(master)
        os.close(slave)
