"""The Xsens sensor → segment mapping through the real server: the inspection that fills the
upload page's selectors (nothing stored), an upload of the real neura-walk set with two extra
Xsens files left out, the mapping and what was ignored in the session's detail, two sensors
on one segment refused (400, nothing stored), a re-mapping that re-imports the kept upload and
re-analyses (same id, owner only, audit-logged), a session whose joint angles were withheld
saying so in the detail and the list, and the schema's migration matching the models."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from _server import ServerProcess, synthetic_capture, wait_ready

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
NEURA = sorted((SHARED / "neura-walk" / "imu").glob("S02-Trial-Walk-1-000_*.txt"))
EXTRAS = [SHARED / "xsens-opensim" / f"MT_012005D6_031-000_{d}.txt"
          for d in ("00B421AF", "00B42263")]
OPENSENSE = SHARED / "xsens-opensim" / "opensense-walk"
#: the neura-walk sensors by segment (../shared/README.md)
NEURA_MAP = {"00B40B91": "pelvis", "00B40C45": "left_thigh", "00B40C3C": "right_thigh",
             "00B40C44": "left_shank", "00B40C47": "right_shank", "00B40C55": "left_foot",
             "00B40C48": "right_foot"}
HEAD = 16 * 1024

pytestmark = pytest.mark.skipif(len(NEURA) != 7 or not all(p.exists() for p in EXTRAS),
                                reason="../shared/data/neura-walk or xsens-opensim missing")


def files_of(paths: list[Path], head: bool = False) -> list[tuple[str, tuple[str, Any]]]:
    return [("file", (p.name, io.BytesIO(p.read_bytes()[:HEAD] if head else p.read_bytes())))
            for p in paths]


def nothing_stored(srv: ServerProcess, c: httpx.Client, before: list[Any]) -> None:
    assert c.get("/api/sessions").json() == before
    assert not any((srv.data_dir / "tmp").iterdir())


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    s = ServerProcess(tmp_path_factory.mktemp("mapping") / "data").start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def walk(srv: ServerProcess) -> dict[str, Any]:
    """The neura-walk set plus two extras (left out), uploaded with the page's mapping."""
    mapping = {**NEURA_MAP, **{p.stem[-8:]: "ignore" for p in EXTRAS}}
    with srv.client() as c:
        r = c.post("/api/sessions", files=files_of(NEURA + EXTRAS),
                   data={"mapping": json.dumps(mapping)})
        assert r.status_code == 202, r.text
        detail = wait_ready(c, r.json()["id"])
    assert detail["state"] == "ready", detail
    return detail


def test_inspection_offers_nothing_new_and_stores_nothing(srv: ServerProcess) -> None:
    _, other = srv.add_user("inspector")
    with srv.client(other) as c:
        before = c.get("/api/sessions").json()
        r = c.post("/api/sessions/inspect", files=files_of(NEURA + EXTRAS, head=True))
        assert r.status_code == 200, r.text
        got = r.json()
        assert got["xsens"] is True
        assert [d["device_id"] for d in got["devices"]] == sorted(
            [*NEURA_MAP, "00B421AF", "00B42263"])
        # a new account, no XML, no module id in the names: nothing to offer
        assert all(d["segment"] is None and d["source"] is None for d in got["devices"])
        d0 = next(d for d in got["devices"] if d["device_id"] == "00B40B91")
        assert d0["files"] == [NEURA[0].name] and d0["rate_hz"] == 100.0
        assert d0["signals"] == ["acc", "gyr", "mag", "orientation"]
        assert got["segments"][0] == "pelvis" and len(got["segments"]) == 7
        nothing_stored(srv, c, before)
        # a module id of the suit in a file name is offered; a CSV is not an Xsens set
        named = [("file", ("walk_M3_00B40C44.txt", io.BytesIO(NEURA[2].read_bytes()[:HEAD])))]
        offer = c.post("/api/sessions/inspect", files=named).json()["devices"][0]
        assert (offer["segment"], offer["source"]) == ("left_shank", "file name")
        csv = [("file", ("walk.csv", io.BytesIO(b"time_s,M1_gyr_x_rad_s\n0,0\n")))]
        assert c.post("/api/sessions/inspect", files=csv).json()["xsens"] is False


def test_inspection_reads_an_opensense_mapping(srv: ServerProcess) -> None:
    paths = sorted(OPENSENSE.iterdir())
    with srv.client() as c:
        got = c.post("/api/sessions/inspect", files=files_of(paths, head=True)).json()
    by_dev = {d["device_id"]: d for d in got["devices"]}
    assert got["mapping_files"] == ["myIMUMappings.xml"]
    assert (by_dev["00B42279"]["segment"], by_dev["00B42279"]["source"]) == \
        ("pelvis", "myIMUMappings.xml")
    assert by_dev["00B42268"]["segment"] == "ignore"  # torso_imu: not on the suit
    assert by_dev["00B42268"]["name_in_model"] == "torso_imu"


def test_a_good_mapping_is_stored_and_shown(srv: ServerProcess, walk: dict[str, Any]) -> None:
    rep = walk["import_report"]
    assert {seg: s["device_id"] for seg, s in rep["sensors"].items()} == \
        {seg: dev for dev, seg in NEURA_MAP.items()}
    assert rep["sensors"]["pelvis"]["file"] == "S02-Trial-Walk-1-000_00B40B91.txt"
    assert rep["ignored"] == [{"file": p.name, "device_id": p.stem[-8:], "reason": "left out"}
                              for p in EXTRAS]
    assert rep["mapping"]["00B421AF"] == "ignore" and rep["mapping"]["00B40C44"] == "left_shank"
    assert isinstance(rep["warnings"], list)
    assert walk["reference"] == {"name": "Xsens", "has_magnetometer": True}
    assert walk["withheld"] == {} and walk["remappable"] is True
    with srv.client() as c:
        listed = next(s for s in c.get("/api/sessions").json() if s["id"] == walk["id"])
        assert listed["withheld"] == {}
        raw = c.get(f"/api/sessions/{walk['id']}/export/raw")
        assert raw.status_code == 200
        assert f"{walk['id']}-upload.zip" in raw.headers["content-disposition"]
        with zipfile.ZipFile(io.BytesIO(raw.content)) as z:
            assert sorted(z.namelist()) == sorted(p.name for p in NEURA + EXTRAS)
            assert z.read(NEURA[0].name) == NEURA[0].read_bytes()
        # the account's next upload of these sensors is offered the same placements
        got = c.post("/api/sessions/inspect", files=files_of(NEURA + EXTRAS, head=True)).json()
    offered = {d["device_id"]: (d["segment"], d["source"]) for d in got["devices"]}
    assert offered == {**{dev: (seg, "previous upload") for dev, seg in NEURA_MAP.items()},
                       **{p.stem[-8:]: ("ignore", "previous upload") for p in EXTRAS}}


def test_two_sensors_on_one_segment_are_refused_and_nothing_is_stored(
        srv: ServerProcess, walk: dict[str, Any]) -> None:
    bad = {**NEURA_MAP, "00B40C44": "left_thigh"}  # the left shank's sensor on the thigh too
    with srv.client() as c:
        before = c.get("/api/sessions").json()
        r = c.post("/api/sessions", files=files_of(NEURA), data={"mapping": json.dumps(bad)})
        assert r.status_code == 400, r.text
        err = r.json()["error"]
        assert err["code"] == "bad_mapping"
        assert "two sensors on one segment" in err["message"]
        assert "left thigh: 00B40C45 and 00B40C44" in err["message"]
        nothing_stored(srv, c, before)
        # a mapping that collides with the upload's own myIMUMappings.xml: the importer's
        # check, across the import process, is a 400 too
        r = c.post("/api/sessions", files=files_of(sorted(OPENSENSE.iterdir())),
                   data={"mapping": json.dumps({"00B42268": "pelvis"})})
        assert r.status_code == 400, r.text
        msg = r.json()["error"]["message"]
        assert "pelvis: " in msg and "00B42279 (myIMUMappings.xml)" in msg and "00B42268" in msg
        r = c.post("/api/sessions", files=files_of(NEURA[:1]),
                   data={"mapping": json.dumps({"00B40B91": "left_elbow"})})
        assert r.status_code == 400 and "'left_elbow' is not a segment" in r.text
        nothing_stored(srv, c, before)


def test_the_detail_carries_heading_checks_range_flags_and_the_limits(
        walk: dict[str, Any]) -> None:
    """What the page names and flags arrives with the session detail: the body's verdict on
    each leg module's magnetometer heading (the left shank and left foot replaced on this
    walk), the physiological range flags of every joint-angle method, and the limits."""
    from fusion.physiology import PHYSIOLOGICAL_RANGE_DEG

    q = walk["quality"]
    shank, foot = q["left_shank"]["heading_check"], q["left_foot"]["heading_check"]
    assert shank["replaced"] and shank["reference"] == "left_thigh"
    assert abs(shank["deviation_deg"]["left_thigh"]) > 90, shank
    assert foot["replaced"] and foot["reference"] == "left_shank"
    for seg in ("left_thigh", "right_thigh", "right_shank", "right_foot"):
        assert q[seg]["heading_check"]["replaced"] is False, (seg, q[seg]["heading_check"])
    assert q["pelvis"]["heading_check"] is None  # not checked: no flexion axis of its own
    assert all(q[s]["orientation_source"] == "fusion" for s in q)

    flags = walk["range_flags"]
    assert set(flags) == {"joint_angles", "constraint_knee_flexion", "constraint_knee_angles"}
    assert set(flags["joint_angles"]) == {f"{s}_{k}" for s in ("left", "right")
                                          for k in ("hip", "knee", "ankle")}
    knee = flags["joint_angles"]["left_knee"]["flexion"]
    assert (knee["low_deg"], knee["high_deg"]) == (-15.0, 150.0)
    assert knee["outside_share"] == 0.0 and knee["worst_deg"] is None  # fixed by the body
    assert set(flags["constraint_knee_flexion"]) == {"left_knee", "right_knee"}
    assert walk["physiological_range_deg"] == {
        k: {a: list(lim) for a, lim in per.items()} for k, per in PHYSIOLOGICAL_RANGE_DEG.items()}


def test_remapping_reimports_and_reanalyses_the_same_session(
        srv: ServerProcess, walk: dict[str, Any]) -> None:
    sid = walk["id"]
    # neither the pelvis nor a thigh: shanks and feet alone cannot say where the body's right
    # is (the legs alone give knees and ankles; tests/test_subsets.py)
    no_pelvis = {**{d: s for d, s in NEURA_MAP.items()
                    if s not in ("pelvis", "left_thigh", "right_thigh")}}
    _, bob = srv.add_user("bob-remap")
    with srv.client(bob) as c:  # not the owner
        assert c.put(f"/api/sessions/{sid}/mapping",
                     json={"mapping": no_pelvis}).status_code == 403
    with srv.client() as c:
        r = c.put(f"/api/sessions/{sid}/mapping",
                  json={"mapping": {**NEURA_MAP, "00B40C48": "left_foot"}})
        assert r.status_code == 400 and r.json()["error"]["code"] == "bad_mapping"
        assert c.get(f"/api/sessions/{sid}").json()["import_report"] == walk["import_report"]
        r = c.put(f"/api/sessions/{sid}/mapping", json={"mapping": no_pelvis})
        assert r.status_code == 202, r.text
        assert r.json()["id"] == sid
        assert c.put(f"/api/sessions/{sid}/mapping", json={"mapping": no_pelvis}
                     ).json()["error"]["code"] in ("busy",)  # the analysis runs
        detail = wait_ready(c, sid)
        assert detail["state"] == "ready", detail
        assert "pelvis" not in detail["import_report"]["sensors"]
        assert {"file": NEURA[0].name, "device_id": "00B40B91", "reason": "left out"} in \
            detail["import_report"]["ignored"]
        # no pelvis and no thigh, no body frame: joint angles withheld, the reason shown
        assert "need a thigh and its shank" in detail["withheld"]["joint_angles"]
        listed = next(s for s in c.get("/api/sessions").json() if s["id"] == sid)
        assert listed["state"] == "ready" and "joint_angles" in listed["withheld"]
        r = c.put(f"/api/sessions/{sid}/mapping",
                  json={"mapping": {**NEURA_MAP, "00B421AF": "ignore"}})
        assert r.status_code == 202, r.text
        detail = wait_ready(c, sid)
        assert detail["withheld"] == {} and len(detail["import_report"]["sensors"]) == 7
        assert len([s for s in c.get("/api/sessions").json() if s["id"] == sid]) == 1
    log = srv._cli("data", "audit", "--session", sid)
    assert log.count(" remap ") == 2 and "sensors=4" in log and "sensors=7" in log


def test_a_session_of_another_format_has_no_mapping_and_names_its_reference(
        srv: ServerProcess) -> None:
    csv = (b"time_s,M1_gyr_x_rad_s,M1_gyr_y_rad_s,M1_gyr_z_rad_s,M1_acc_x_m_s2,"
           b"M1_acc_y_m_s2,M1_acc_z_m_s2\n"
           + b"".join(f"{k / 100},0,0,0,0,0,9.81\n".encode() for k in range(400)))
    with srv.client() as c:
        r = c.post("/api/sessions", files=[("file", ("pelvis.csv", io.BytesIO(csv)))])
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        detail = wait_ready(c, sid)
        assert detail["state"] == "ready", detail
        assert detail["reference"] is None and detail["remappable"] is False
        r = c.put(f"/api/sessions/{sid}/mapping", json={"mapping": {"00B40B91": "pelvis"}})
        assert r.status_code == 409 and r.json()["error"]["code"] == "not_xsens"
        r = c.post("/api/sessions", files=[("file", ("walk.cap", io.BytesIO(
            synthetic_capture(5))))])
        assert r.status_code == 202, r.text
        detail = wait_ready(c, r.json()["id"])
        assert detail["reference"] == {"name": "DMP", "has_magnetometer": False}
        assert detail["withheld"] == {} and detail["import_report"]["warnings"] == []


def test_the_migrations_build_the_models_schema(tmp_path: Path) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from app.db import make_engine, migrate
    from app.models import Base

    url = f"sqlite:///{tmp_path / 'schema.db'}"
    migrate(url)
    with make_engine(url).connect() as conn:
        assert compare_metadata(MigrationContext.configure(conn), Base.metadata) == []


def test_an_xml_mapped_sensor_can_be_left_out_and_is_listed_with_why(tmp_path: Path) -> None:
    from app.importers.registry import import_xsens_files

    paths = sorted(OPENSENSE.iterdir())
    res = import_xsens_files(paths, [p.name for p in paths], {"00B421E6": "ignore"})
    rep = res.report
    assert "left_foot" not in rep["sensors"] and len(rep["sensors"]) == 6
    why = {x["device_id"]: x["reason"] for x in rep["ignored"]}
    assert why == {"00B421E6": "left out",
                   "00B42268": "torso_imu in myIMUMappings.xml: not a segment of the suit"}
    assert rep["mapping"]["00B421E6"] == "ignore" and rep["mapping"]["00B42279"] == "pelvis"


def test_import_errors_cross_the_import_process_unchanged() -> None:
    import pickle

    from app.importers import ImportFormatError, MappingError

    for err in (ImportFormatError("non-numeric cell 'x'", path="walk.csv", line=3,
                                  column="Acc_X"),
                MappingError("two sensors on one segment", path="a.txt, b.txt")):
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err)  # no "<text>: " prefix
        assert (back.file, back.line, back.column) == (err.file, err.line, err.column)
