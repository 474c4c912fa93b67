"""A module calibration is physically plausible or it is not stored, and a stored one that is
not is never applied.

Tried: the attack's record (all-zero soft-iron matrix, hard iron 1e9, field norm −5, dip 999°)
and each fault alone — a soft-iron matrix that is not positive-definite, one that is singular,
one badly conditioned, hard iron beyond the HMC5883L's ±8.1 G, a field norm of 0, 3 and 900
µT, a dip past ±90°, a gyro offset beyond the MPU-6050's ±250 °/s, NaN in any number — read
as the API and the analysis read records (``CalibrationRecord.from_dict``): each refused,
naming what is wrong; the synthetic suit's own figure-eight calibrations and the identity
pass. On a real server: the attack's record PUT — once 200, after which every upload using
the module failed its analysis — is now 422 and nothing is stored; a record the old server
stored anyway (written into its database) and already copied into an old session is left out
when that session is analysed again (after a restart), its analysis ready and saying why the
module went uncalibrated; it is not copied into a new session either.
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Iterator
from typing import Any

import pytest
from _server import ServerProcess, synthetic_capture, wait_ready

from fusion import CalibrationRecord
from fusion.synthetic.protocols import suit_calibrations

ATTACK = {"version": 1, "module": "M3", "created": "2026-12-01T10:00:00Z",
          "gyro_offset_rad_s": [0.0, 0.0, 0.0], "hard_iron": [1e9, 0.0, 0.0],
          "soft_iron": [[0.0] * 3] * 3, "field_norm": -5.0, "dip_deg": 999.0,
          "residual": 0.01, "n_samples": 1000, "source": "attack", "method": "ellipsoid-lsq",
          "coverage": 1.0}


def _good() -> dict[str, Any]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return suit_calibrations(seed=0, profile="clean", modules=("M3",))["M3"].to_dict()


def test_the_attack_record_is_refused_naming_every_fault() -> None:
    with pytest.raises(ValueError) as err:
        CalibrationRecord.from_dict(ATTACK)
    text = str(err.value)
    for words in ("soft_iron", "hard_iron", "field_norm", "dip_deg"):
        assert words in text, text


@pytest.mark.parametrize(("field", "value", "words"), [
    ("soft_iron", [[1, 0, 0], [0, 1, 0], [0, 0, -1]], "positive-definite"),
    ("soft_iron", [[1, 0, 0], [0, 1, 0], [0, 0, 0]], "positive-definite"),
    ("soft_iron", [[8, 0, 0], [0, 1, 0], [0, 0, 1 / 8]], "conditioned"),
    ("hard_iron", [900.0, 0, 0], "hard_iron"),
    ("field_norm", 0.0, "field_norm"),
    ("field_norm", 3.0, "field_norm"),
    ("field_norm", 900.0, "field_norm"),
    ("dip_deg", -90.5, "dip_deg"),
    ("gyro_offset_rad_s", [0.0, 5.0, 0.0], "gyro_offset"),
    ("field_norm", float("nan"), "field_norm"),
    ("dip_deg", float("inf"), "dip_deg"),
    ("residual", float("nan"), "residual"),
    ("hard_iron", [float("nan"), 0, 0], "hard_iron"),
    ("coverage", 1.5, "coverage"),
])
def test_each_implausible_field_is_refused(field: str, value: Any, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        CalibrationRecord.from_dict({**_good(), field: value})


def test_real_calibrations_and_the_identity_pass() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for profile in ("ideal", "clean", "paper_hardware"):
            for rec in suit_calibrations(seed=1, profile=profile).values():
                back = CalibrationRecord.from_dict(rec.to_dict())
                assert back.to_dict() == rec.to_dict()
    ident = CalibrationRecord.identity("M1")
    assert CalibrationRecord.from_dict(ident.to_dict()).to_dict() == ident.to_dict()


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    server = ServerProcess(tmp_path_factory.mktemp("calplaus") / "data").start()
    yield server
    server.stop()


def _upload(c: Any, seed: int) -> dict[str, Any]:
    r = c.post("/api/sessions", files=[("file", (f"w{seed}.cap",
                                                 io.BytesIO(synthetic_capture(seed))))])
    assert r.status_code == 202, r.text
    return wait_ready(c, r.json()["id"])


def _store_raw(srv: ServerProcess, module: str, record: dict[str, Any]) -> None:
    """As the old server stored whatever it was sent."""
    from sqlalchemy import select

    from app.db import Database
    from app.models import Module, utcnow

    db = Database(f"sqlite:///{srv.data_dir / 'gaitdash.db'}")
    try:
        with db.session() as s:
            m = s.scalar(select(Module).where(Module.module_code == module))
            if m is None:
                m = Module(module_code=module)
                s.add(m)
            m.calibration, m.calibrated_at = record, utcnow()
    finally:
        db.dispose()


def test_the_api_refuses_it_and_stores_nothing(srv: ServerProcess) -> None:
    with srv.client() as c:
        r = c.put("/api/modules/M3/calibration", json=ATTACK)
        assert r.status_code == 422, r.text
        assert r.json()["error"]["code"] == "bad_calibration"
        assert "positive-definite" in r.json()["error"]["message"]
        assert all(m["module_code"] != "M3" or m["calibration"] is None
                   for m in c.get("/api/modules").json())
        good = c.put("/api/modules/M3/calibration", json=_good())
        assert good.status_code == 200, good.text
        detail = _upload(c, 0)
        assert detail["state"] == "ready" and detail["calibrated_modules"] == ["M3"]


def test_a_stored_implausible_record_is_never_applied(srv: ServerProcess) -> None:
    with srv.client() as c:
        old = _upload(c, 1)
        assert old["calibrated_modules"] == ["M3"]
    # the old server stored the attack's record; a session of that time copied it too, and
    # its analysis is queued again (as a restart finds it)
    _store_raw(srv, "M3", ATTACK)
    from app.db import Database
    from app.models import Job, Session

    srv.stop()
    db = Database(f"sqlite:///{srv.data_dir / 'gaitdash.db'}")
    try:
        with db.session() as s:
            sess = s.get(Session, old["id"])
            assert sess is not None
            sess.calibration_used, sess.state = {"M3": ATTACK}, "analysing"
            s.add(Job(session_id=sess.id, state="queued", stage="queued"))
    finally:
        db.dispose()
    srv.start()
    with srv.client() as c:
        redone = wait_ready(c, old["id"])
        assert redone["state"] == "ready", redone
        assert any("M3" in n and "calibration" in n for n in redone["notes_analysis"]), \
            redone["notes_analysis"]
        new = _upload(c, 2)
        assert new["state"] == "ready", new
        assert new["calibrated_modules"] == []  # not copied into the new session
        modules = {m["module_code"]: m for m in c.get("/api/modules").json()}
        assert modules["M3"]["calibration"] is not None  # still listed, as it is stored
