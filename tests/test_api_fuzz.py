"""The whole HTTP API under a property-based fuzzer: schemathesis generates requests from the
server's own OpenAPI schema (valid, invalid, wrong media types, stateful sequences) against a
real server with the demo session and the emulated suit, and no response may be a 5xx —
twice: signed in (the administrator's bearer token on every request, the schema fetched with
it too) and with no credential at all (every route but the public ones answers 401 or a 4xx
that comes before sign-in, never a 2xx, never a 5xx).

It found, and this keeps found: a JSON body sent as ``text/plain`` answered 500 instead of
422 (the validation error held the raw bytes, which do not serialise).

Mixed into the generated cases (``tests/fuzz_hooks.py``, about one case in ten each): a number
of the body or query made ``NaN``, ``Infinity`` or ``1e999`` (once 500s and stored nulls), and
a 2 MiB multipart body to every operation but the uploads (once buffered whole, uncapped):
signed in, every such probe answers 422 ``finite_number`` / 413 ``body_too_large``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any, NamedTuple
from urllib.parse import urlsplit

from _server import ServerProcess, wait_ready
from fuzz_hooks import PROBE

SCHEMATHESIS = Path(sys.executable).parent / "schemathesis"
EXAMPLES = 30  # per operation and run
#: what answers without a credential (app/auth.py PUBLIC_ROUTES, as in the schema)
PUBLIC = {("GET", "/api/health"), ("POST", "/api/auth/login"), ("POST", "/api/auth/tokens"),
          ("POST", "/api/auth/review")}
#: left out of the signed-in run: it revokes the fuzzer's own token, and every later request
#: of the run would be an anonymous one (it is fuzzed in the anonymous run)
REVOKES_OWN_TOKEN = "/api/auth/logout"


class Sent(NamedTuple):
    """One request the fuzzer sent and what it got: the error code and, for a validation
    error, its kinds (``json_invalid``: the body was not JSON at all); ``probe``: the
    ``fuzz_hooks`` probe it carried (``""``: none)."""

    method: str
    path: str
    status: int
    code: str
    kinds: frozenset[str]
    probe: str = ""

    @property
    def public(self) -> bool:
        return (self.method.replace("HEAD", "GET"), self.path) in PUBLIC


def _sent(entry: dict[str, Any]) -> Sent:
    code, kinds = "", frozenset[str]()
    with contextlib.suppress(ValueError, KeyError, TypeError, AttributeError):
        error = json.loads(entry["response"]["content"]["text"])["error"]
        code = str(error["code"])
        if isinstance(error.get("detail"), dict):
            kinds = frozenset(str(e["type"]) for e in error["detail"].get("errors", []))
    probe = next((str(h["value"]) for h in entry["request"].get("headers", [])
                  if str(h.get("name", "")).lower() == PROBE.lower()), "")
    return Sent(entry["request"]["method"], urlsplit(entry["request"]["url"]).path,
                int(entry["response"]["status"]), code, kinds, probe)


def _fuzz(srv: ServerProcess, schema: str, tmp_path: Path, name: str, *extra: str
          ) -> tuple[subprocess.CompletedProcess[str], int, list[Sent]]:
    """One schemathesis run: its result, the number of test cases it generated, and every
    request it sent (from its HAR report)."""
    har = tmp_path / f"{name}.har"
    run = subprocess.run(
        [str(SCHEMATHESIS), "run", schema, "--url", srv.url, "--checks",
         "not_a_server_error,probes_are_refused",
         "--max-examples", str(EXAMPLES), "--seed", "1", "--no-color", "--report", "har",
         "--report-har-path", str(har), *extra],
        capture_output=True, text=True, timeout=600, cwd=tmp_path,  # its cache there
        env={**os.environ, "SCHEMATHESIS_HOOKS": "fuzz_hooks",
             "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent),
                                            os.environ.get("PYTHONPATH", "")])})
    out = run.stdout + run.stderr
    cases = re.search(r"(\d+) generated", out)
    sent = [_sent(e) for e in json.loads(har.read_text())["log"]["entries"]] \
        if har.exists() else []
    return run, int(cases[1]) if cases else 0, sent


def _statuses(sent: list[Sent]) -> str:
    return ", ".join(f"{s}: {n}" for s, n in sorted(Counter(r.status for r in sent).items()))


def test_no_request_the_schema_allows_or_nearly_allows_makes_a_5xx(tmp_path: Path) -> None:
    with ServerProcess(tmp_path / "data", demo=True, args=["--emulator"]) as srv, \
            srv.client() as c:
        wait_ready(c, c.get("/api/sessions").json()[0]["id"])
        schema = c.get("/openapi.json")
        assert schema.status_code == 200
        (tmp_path / "openapi.json").write_bytes(schema.content)
        operations = {(m.upper(), p) for p, ops in schema.json()["paths"].items() for m in ops}
        assert operations >= PUBLIC
        # signed in: the schema is fetched with the token too (it needs a principal)
        signed_in, n_signed_in, sent_signed_in = _fuzz(
            srv, f"{srv.url}/openapi.json", tmp_path, "signed-in",
            "--header", f"Authorization: Bearer {srv.token}",
            "--exclude-path", REVOKES_OWN_TOKEN)
        still = c.get("/api/auth/me")  # the whole run was made signed in
        # anonymous: the schema from the file (a stranger cannot read it)
        anonymous, n_anonymous, sent_anonymous = _fuzz(
            srv, str(tmp_path / "openapi.json"), tmp_path, "anonymous")
        log = srv.log.read_text()[-6000:]
    print(f"\nschemathesis signed in: {n_signed_in} test cases, {len(sent_signed_in)} "
          f"requests ({_statuses(sent_signed_in)})"
          f"\nschemathesis anonymous: {n_anonymous} test cases, {len(sent_anonymous)} "
          f"requests ({_statuses(sent_anonymous)})")
    for run in (signed_in, anonymous):
        out = run.stdout + run.stderr
        assert run.returncode == 0, out[-4000:] + "\n--- server log ---\n" + log
    assert not [r for r in sent_signed_in + sent_anonymous if r.status >= 500]
    assert n_signed_in > 500, (signed_in.stdout + signed_in.stderr)[-2000:]
    assert n_anonymous > 500, (anonymous.stdout + anonymous.stderr)[-2000:]
    # signed in: every request got past sign-in; a 401 only where a sign-in route itself
    # refused the password or link it was sent
    assert still.status_code == 200, still.text
    refused = {(r.path, r.code) for r in sent_signed_in if r.status == 401}
    assert all(p.startswith("/api/auth/") and code in ("bad_credentials", "link_invalid")
               for p, code in refused), refused
    assert sum(200 <= r.status < 300 for r in sent_signed_in if not r.public) > 100
    # anonymous: every private route answered 401 — before its body was read or parsed
    # (app.gate), whatever method, body or parameters the fuzzer tried
    private = [r for r in sent_anonymous if not r.public]
    leaked = sorted({(r.method, r.path, r.status, r.code) for r in private
                     if (r.status, r.code) != (401, "unauthenticated")})
    assert not leaked, leaked
    assert len(private) > 500, _statuses(sent_anonymous)
    # the probes: signed in, every one refused for what it carried; anonymous, a private
    # route's 401 comes first
    probes = [r for r in sent_signed_in if r.probe]
    oversized = [r for r in probes if r.probe == "oversized"]
    nonfinite = [r for r in probes if r.probe == "nonfinite"]
    print(f"probes signed in: {len(oversized)} oversized multipart, {len(nonfinite)} "
          "non-finite numbers")
    assert len(oversized) > 100 and len(nonfinite) > 20, (len(oversized), len(nonfinite))
    wrong = sorted({(r.method, r.path, r.status, r.code) for r in oversized
                    if (r.status, r.code) != (413, "body_too_large")})
    assert not wrong, wrong
    wrong = sorted({(r.method, r.path, r.status, r.code, tuple(sorted(r.kinds)))
                    for r in nonfinite if r.status != 422 or ("finite_number" not in r.kinds
                                           and not r.path.startswith("/api/modules/"))})
    assert not wrong, wrong
    reached = {r.path.rsplit("/", 1)[-1] if r.path.startswith("/api/sessions/") else r.path
               for r in nonfinite}
    assert reached >= {"/api/subjects", "/api/auth/tokens", "series", "markers"}, reached
    anonymous_probes = [r for r in sent_anonymous if r.probe]
    assert anonymous_probes and all(400 <= r.status < 500 for r in anonymous_probes)
