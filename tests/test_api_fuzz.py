"""The whole HTTP API under a property-based fuzzer: schemathesis generates requests from the
server's own OpenAPI schema (valid, invalid, wrong media types, stateful sequences) against a
real server with the demo session and the emulated suit, and no response may be a 5xx.

It found, and this keeps found: a JSON body sent as ``text/plain`` answered 500 instead of
422 (the validation error held the raw bytes, which do not serialise).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from _server import ServerProcess, wait_ready

SCHEMATHESIS = Path(sys.executable).parent / "schemathesis"


def test_no_request_the_schema_allows_or_nearly_allows_makes_a_5xx(tmp_path: Path) -> None:
    with ServerProcess(tmp_path / "data", demo=True, args=["--emulator"]) as srv, \
            srv.client() as c:
        wait_ready(c, c.get("/api/sessions").json()[0]["id"])
        run = subprocess.run(
            [str(SCHEMATHESIS), "run", f"{srv.url}/openapi.json", "--checks",
             "not_a_server_error", "--max-examples", "30", "--seed", "1",
             "--no-color"],
            capture_output=True, text=True, timeout=600, cwd=tmp_path)  # its cache there
        log = srv.log.read_text()[-6000:]
    out = run.stdout + run.stderr
    cases = re.search(r"(\d+) generated", out)
    print(f"\nschemathesis: {cases[0] if cases else '?'} test cases")
    assert run.returncode == 0, out[-4000:] + "\n--- server log ---\n" + log
    assert cases and int(cases[1]) > 500, out[-2000:]
