"""Joint angles against Vicon on a real walk, through the upload path, beside the Xsens filter.

Usage (from the repository root)::

    python -m bench.neura_walk                 # the table
    python -m bench.neura_walk --json          # the same numbers, machine-readable
    python -m bench.neura_walk --conventions   # the evidence for the Vicon conventions used

Data: ``../shared/data/neura-walk`` (L. Sy et al., "Estimating lower limb kinematics using a
reduced wearable sensor count", IEEE Trans. Biomed. Eng. 2020; GPL-3.0): seven Xsens MTw
exports (raw acc/gyr/mag + the Xsens filter's quaternion, 100 Hz, 2503 samples) and the Vicon
model of the same trial, sample-for-sample.

The estimate is what a user of the dashboard sees: the seven files through the upload importer
with the sensor → segment mapping, the recording through the session export the analysis job
reads back, :func:`fusion.analyse_recording` with the server's default filter form
(``GAITDASH_FILTER``, extended by default; no module calibration: a fresh server has none for
these devices; the import report's strides), the result through the stored ``.npz`` and the
``/series`` payload at full resolution. Methods (the page's lines): ``9-axis`` (``joints``),
``hinge heading`` (``hinge_knees``: the shank's heading from the knee hinge; the page draws its
adduction and rotation, its flexion is reported but not drawn), ``no magnetometer``
(``constraint_knees``) and, as the baseline, ``Xsens filter`` (``reference_joints``: the
vendor's orientations through our stage 2).

Vicon conventions (established from the file, see ``--conventions``): the segment arrays
(``Root``, ``L_Femur`` …) are helical vectors in degrees (segment → lab) and positions in mm;
segment axes x left, y up, z anterior. Each joint array is the intrinsic X-Y-Z Cardan sequence of
``R_proximalᵀ·R_distal`` (to 0.00°; the ankle's x with a constant 15° offset; the knee is a pure
hinge about x, one column). In our convention (:mod:`fusion.conventions`): flexion = −x (hip),
+x (knee), dorsiflexion = −x (ankle); adduction (ankle: inversion) = ±z, internal rotation = ±y,
+ on the right, − on the left. Note the X-Y-Z order puts axial rotation in the middle: at ±90°
of it x and z are undefined (the left hip's 75° "flexion" spike at 15.5 s is such a place).

The truth, in our convention: flexion by one planar definition for Vicon's model segments and
for the markers alike (:func:`planar_flexion`: the distal long axis — the foot's HEE→TOE axis at
the ankle — in the proximal segment's sagittal plane). It *is* Vicon's own angle at knee and
ankle (to 0.00°) and the Grood–Suntay Z-X-Y flexion at the hip, where Vicon's X-Y-Z mixes the
left femur's 34° standing axial offset into flexion (11.4° RMSE, the spike included). Hip
adduction and rotation: Z-X-Y of Vicon's segments. Knee adduction and rotation: Vicon's knee is
a hinge, so the markers are the only truth. Ankle inversion and rotation: Vicon's own,
unconfirmed (two foot markers cannot give the foot's roll; Vicon's foot frame sits rolled 44° /
27° at standing, so a Z-X-Y of it would mix). Marker frames (own code, Plug-in-Gait joint
centres and markers): pelvis from ASIS/PSIS, thigh from HJC, KJC, KNE, shank from KJC, AJC,
ANK, foot from HEE→TOE with the shank's lateral axis.

"Clean": every series (truth and estimate) is zeroed on the mean of the standing window
:data:`STANDING_S` and scored over the walk :data:`WALK_S`, on the samples where (1) the middle
Cardan angle of the sequence the truth came from is within :data:`GIMBAL_LIMIT_DEG`, (2) the
truth does not step more than :data:`WRAP_DEG_PER_SAMPLE` between samples, (3) the markers the
joint's recomputation reads are present, and (4) where the markers can confirm the angle (hip,
ankle dorsiflexion) Vicon and the markers agree within :data:`CLEAN_TOLERANCE_DEG`; a rejected
sample takes :data:`CLEAN_MARGIN_S` either side with it. Knee flexion is scored over the whole
walk, (1)–(3) only: the issue's criterion (Vicon and the markers differ by 5.6° RMSE on the left
knee, 2.0° on the right: the truth is no better than that there).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Final

import numpy as np

from bench._common import shared_dir
from fusion.conventions import JOINT_ANGLE_NAMES, JOINTS

#: Sensor id → segment (the trial's documented placement).
DEVICE_SEGMENTS: Final[dict[str, str]] = {
    "00B40B91": "pelvis",
    "00B40C45": "left_thigh",
    "00B40C3C": "right_thigh",
    "00B40C44": "left_shank",
    "00B40C47": "right_shank",
    "00B40C55": "left_foot",
    "00B40C48": "right_foot",
}
TRIAL: Final = "S02-Trial-Walk-1"
RATE_HZ: Final = 100.0
#: both zeroed on the mean of this window (s): standing still, the pelvis at rest 2.3–10.9 s
STANDING_S: Final = (2.0, 9.0)
#: the walk out, the turn (≈ 15.4 s) and the walk back (s)
WALK_S: Final = (10.5, 20.5)
#: Vicon and the marker-recomputed angle must agree this closely (deg) for a clean sample
CLEAN_TOLERANCE_DEG: Final = 5.0
#: X-Y-Z Cardan: x and z are undefined at ±90° of the middle (axial) angle; trusted below this
GIMBAL_LIMIT_DEG: Final = 60.0
#: a larger step between samples (deg; 1000 °/s at 100 Hz) is a wrap or a marker swap
WRAP_DEG_PER_SAMPLE: Final = 10.0
#: a rejected sample takes its neighbours within this (s): an artefact's flanks are suspect too
CLEAN_MARGIN_S: Final = 0.1

#: Method → (the ``/series`` kind it comes from, the angles the page draws of it).
METHODS: Final[dict[str, tuple[str, tuple[str, ...]]]] = {
    "9-axis": ("joints", ("flexion", "adduction", "internal_rotation", "dorsiflexion",
                          "inversion")),
    "hinge heading": ("hinge_knees", ("adduction", "internal_rotation")),
    "no magnetometer": ("constraint_knees", ("flexion",)),
    "Xsens filter": ("reference_joints", ()),
}

_SIDES: Final = ("left", "right")
_SIDE_SIGN: Final = {"left": -1.0, "right": 1.0}
#: Vicon joint array per (side, kind); the knee's is one column (a hinge)
_VICON_JOINT: Final = {"hip": "Root_{S}_Femur", "knee": "{S}_Femur_{S}_Tibia",
                       "ankle": "{S}_Tibia_{S}_Foot"}
_VICON_SEGMENT: Final = {"pelvis": "Root", "thigh": "{S}_Femur", "shank": "{S}_Tibia",
                         "foot": "{S}_Foot"}
#: markers (and Plug-in-Gait joint centres) each joint's recomputation reads
_JOINT_MARKERS: Final = {
    "hip": ("LASI", "RASI", "LPSI", "RPSI", "{S}HJC", "{S}KJC", "{S}KNE"),
    "knee": ("{S}HJC", "{S}KJC", "{S}KNE", "{S}AJC", "{S}ANK"),
    "ankle": ("{S}KJC", "{S}AJC", "{S}ANK", "{S}HEE", "{S}TOE"),
}
#: (kind, angle) → how the truth is confirmed: "markers" (clean = agrees with them), "walk"
#: (no confirmation asked: the issue's knee criterion), "unconfirmed" (markers cannot tell),
#: "markers only" (Vicon has no such angle: the markers are the truth)
CONFIRMATION: Final[dict[tuple[str, str], str]] = {
    ("hip", "flexion"): "markers", ("hip", "adduction"): "markers",
    ("hip", "internal_rotation"): "markers",
    ("knee", "flexion"): "walk", ("knee", "adduction"): "markers only",
    ("knee", "internal_rotation"): "markers only",
    ("ankle", "dorsiflexion"): "markers", ("ankle", "inversion"): "unconfirmed",
    ("ankle", "internal_rotation"): "unconfirmed",
}
_TRUTH_LABEL: Final = {"markers": "Vicon, clean", "walk": "Vicon", "unconfirmed":
                       "Vicon, unconf.", "markers only": "markers"}


def neura_dir(root: Path | None = None) -> Path:
    """The trial's folder: ``root`` or ``$GAITDASH_SHARED/data/neura-walk``."""
    return shared_dir() / "data" / "neura-walk" if root is None else Path(root)


def imu_files(root: Path | None = None) -> list[Path]:
    """The seven Xsens exports of the trial, in the order of :data:`DEVICE_SEGMENTS`."""
    d = neura_dir(root) / "imu"
    return [d / f"{TRIAL}-000_{dev}.txt" for dev in DEVICE_SEGMENTS]


def vicon_file(root: Path | None = None) -> Path:
    return neura_dir(root) / "vicon" / f"{TRIAL}.mat"


def available(root: Path | None = None) -> bool:
    """True when all seven exports and the Vicon file are there."""
    return vicon_file(root).is_file() and all(p.is_file() for p in imu_files(root))


def load_vicon(root: Path | None = None) -> dict[str, np.ndarray]:
    """The Vicon file's arrays by name (float64; the (1, N) hinge arrays as (N,))."""
    from scipy.io import loadmat

    raw = loadmat(vicon_file(root))
    return {k: np.asarray(v, dtype=np.float64).squeeze() for k, v in raw.items()
            if not k.startswith("__")}


# ------------------------------------------------------------------------------ rotations

def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _frame(primary: np.ndarray, hint: np.ndarray, axes: str) -> np.ndarray:
    """(N,3,3) ISB frames (columns X anterior, Y up, Z right) from a primary axis and a hint
    made orthogonal to it: ``axes`` "yz" (primary Y, hint Z), "zx" or "xz"."""
    p = _unit(primary)
    h = _unit(hint - np.sum(hint * p, axis=-1, keepdims=True) * p)
    if axes == "yz":
        y, z = p, h
        x = np.cross(y, z)
    elif axes == "zx":
        z, x = p, h
        y = np.cross(z, x)
    elif axes == "xz":
        x, z = p, h
        y = np.cross(z, x)
    else:
        raise ValueError(axes)
    return np.stack([x, y, z], axis=-1)


def _vicon_segment_dcm(v: Mapping[str, np.ndarray], name: str) -> np.ndarray:
    """A Vicon segment's orientation (segment → lab) from its helical vector (deg)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(v[name][:, :3])).as_matrix()


def _cardan(rel: np.ndarray, seq: str) -> np.ndarray:
    """Cardan angles (deg) of (N,3,3) rotations, scipy's intrinsic ``seq`` (e.g. "XYZ")."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(rel).as_euler(seq, degrees=True))


def _relative(prox: np.ndarray, dist: np.ndarray) -> np.ndarray:
    return np.einsum("nji,njk->nik", prox, dist)


# ----------------------------------------------------------------------------- the truth

#: Vicon segment axes (x left, y up, z anterior) → ISB (X anterior, Y up, Z right): the
#: columns are the ISB axes in Vicon segment coordinates
_VICON_TO_ISB: Final = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
_CHAIN: Final = {"hip": ("pelvis", "thigh"), "knee": ("thigh", "shank"),
                 "ankle": ("shank", "foot")}


def _segment(side: str, seg: str) -> str:
    return seg if seg == "pelvis" else f"{side}_{seg}"


def vicon_frames(v: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """ISB frames (N,3,3) of Vicon's seven model segments."""
    out = {}
    for side in _SIDES:
        S = side[0].upper()
        for seg, name in _VICON_SEGMENT.items():
            out[_segment(side, seg)] = _vicon_segment_dcm(v, name.format(S=S)) @ _VICON_TO_ISB
    return out


def marker_frames(v: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """ISB frames (N,3,3) of the seven segments from markers and joint centres."""
    asis = (v["LASI"] + v["RASI"]) / 2
    psis = (v["LPSI"] + v["RPSI"]) / 2
    frames = {"pelvis": _frame(v["RASI"] - v["LASI"], asis - psis, "zx")}
    for side in _SIDES:
        S = side[0].upper()
        out = 1.0 if side == "right" else -1.0  # lateral → right

        def lateral(marker: str, centre: str, S: str = S, out: float = out) -> np.ndarray:
            return out * (v[S + marker] - v[S + centre])

        frames[f"{side}_thigh"] = _frame(v[S + "HJC"] - v[S + "KJC"], lateral("KNE", "KJC"),
                                         "yz")
        shank = _frame(v[S + "KJC"] - v[S + "AJC"], lateral("ANK", "AJC"), "yz")
        frames[f"{side}_shank"] = shank
        # two foot markers: the foot's roll is borrowed from the shank (no inversion)
        frames[f"{side}_foot"] = _frame(v[S + "TOE"] - v[S + "HEE"], shank[..., 2], "xz")
    return frames


def _sagittal_angle(frame: np.ndarray, vec: np.ndarray, ref: str) -> np.ndarray:
    """Angle (deg) of ``vec`` projected on the frame's X-Y (sagittal) plane, from −Y
    ("down", positive towards +X) or from +X ("ahead", positive towards +Y). A rotation about
    the frame's Z turns any vector's projection by exactly its angle."""
    local = np.einsum("nji,nj->ni", frame, vec)
    if ref == "down":
        return np.degrees(np.arctan2(local[:, 0], -local[:, 1]))
    return np.degrees(np.arctan2(local[:, 1], local[:, 0]))


def planar_flexion(frames: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Flexion (N,) by the planar definitions: hip = the thigh's long axis in the pelvis'
    sagittal plane, knee = the shank's in the thigh's (flexion +: the shank behind), ankle =
    the foot's long axis (X) in the shank's (dorsiflexion +). For hip and knee this is the
    Grood–Suntay (Z-X-Y) flexion exactly, whatever the axial rotation."""
    out = {}
    for side in _SIDES:
        f = {seg: frames[_segment(side, seg)] for seg in ("pelvis", "thigh", "shank", "foot")}
        out[f"{side}_hip"] = _sagittal_angle(f["pelvis"], -f["thigh"][..., 1], "down")
        out[f"{side}_knee"] = -_sagittal_angle(f["thigh"], -f["shank"][..., 1], "down")
        out[f"{side}_ankle"] = _sagittal_angle(f["shank"], f["foot"][..., 0], "ahead")
    return out


def jcs_angles(frames: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """(N,3) flexion, adduction, internal rotation by the Z-X-Y (Grood–Suntay / ISB) sequence
    of ``R_proxᵀ·R_dist`` in ISB axes, signs as :mod:`fusion.conventions` (own code: scipy)."""
    flex_sign = {"hip": 1.0, "knee": -1.0, "ankle": 1.0}
    out = {}
    for side in _SIDES:
        for kind, (prox, dist) in _CHAIN.items():
            zxy = _cardan(_relative(frames[_segment(side, prox)],
                                    frames[_segment(side, dist)]), "ZXY")
            s = _SIDE_SIGN[side]
            out[f"{side}_{kind}"] = np.stack([flex_sign[kind] * zxy[:, 0], s * zxy[:, 1],
                                              s * zxy[:, 2]], axis=-1)
    return out


def vicon_as_given(v: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Vicon's joint arrays as they are, only signed and ordered like ours: flexion = −x
    (hip), +x (knee), −x (ankle); adduction / inversion = ±z, internal rotation = ±y (+ right,
    − left); the knee's adduction and rotation NaN (a hinge). Not zeroed. Beware: X-Y-Z puts
    the axial rotation in the middle, so with the left femur's 34° standing axial offset the
    hip's x mixes in adduction, and near ±90° of y x and z are undefined."""
    out: dict[str, np.ndarray] = {}
    for side in _SIDES:
        s, S = _SIDE_SIGN[side], side[0].upper()
        for kind, name in _VICON_JOINT.items():
            a = v[name.format(S=S)]
            if kind == "knee":
                nan = np.full(a.shape, np.nan)
                out[f"{side}_knee"] = np.stack([a, nan, nan], axis=-1)
            else:
                out[f"{side}_{kind}"] = np.stack([-a[:, 0], s * a[:, 2], s * a[:, 1]], axis=-1)
    return out


def vicon_angles(v: Mapping[str, np.ndarray]) -> tuple[dict[str, np.ndarray],
                                                        dict[str, np.ndarray]]:
    """Vicon's model in our convention (not zeroed), and per angle the middle Cardan angle of
    the sequence it came from (NaN: none, the planar flexion). Flexion: :func:`planar_flexion`
    of Vicon's segments (the same as Vicon's own angle for knee and ankle, to 0.00°; the
    Z-X-Y flexion for the hip). Hip adduction and rotation: Z-X-Y of Vicon's segments. Knee
    adduction and rotation: NaN (a hinge). Ankle inversion and rotation: Vicon's own (X-Y-Z
    about the model's foot axes, which sit rolled 44° / 27° (left / right) about the foot's
    long axis at standing: the Z-X-Y of them would mix)."""
    frames = vicon_frames(v)
    flex, jcs, given = planar_flexion(frames), jcs_angles(frames), vicon_as_given(v)
    angles: dict[str, np.ndarray] = {}
    middle: dict[str, np.ndarray] = {}
    for side in _SIDES:
        S = side[0].upper()
        for kind in _CHAIN:
            j = f"{side}_{kind}"
            n = flex[j].shape[0]
            mid = np.full((n, 3), np.nan)
            if kind == "hip":
                a = np.stack([flex[j], jcs[j][:, 1], jcs[j][:, 2]], axis=-1)
                mid[:, 1:] = np.abs(jcs[j][:, 1:2])
            elif kind == "knee":
                a = np.stack([flex[j], given[j][:, 1], given[j][:, 2]], axis=-1)
            else:
                a = np.stack([flex[j], given[j][:, 1], given[j][:, 2]], axis=-1)
                mid[:, 1:] = np.abs(v[_VICON_JOINT["ankle"].format(S=S)][:, 1:2])
            angles[j], middle[j] = a, mid
    return angles, middle


def marker_angles(v: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Joint angles (N,3) recomputed from markers and joint centres, not zeroed: flexion by
    :func:`planar_flexion`, adduction and rotation by :func:`jcs_angles` of
    :func:`marker_frames`; ankle inversion NaN (two foot markers cannot give it)."""
    frames = marker_frames(v)
    flex, jcs = planar_flexion(frames), jcs_angles(frames)
    out = {}
    for j, a in jcs.items():
        add = np.full(a.shape[0], np.nan) if j.endswith("ankle") else a[:, 1]
        out[j] = np.stack([flex[j], add, a[:, 2]], axis=-1)
    return out


def _window(time_s: np.ndarray, span: tuple[float, float]) -> np.ndarray:
    return (time_s >= span[0]) & (time_s <= span[1])


def _zeroed(a: np.ndarray, standing: np.ndarray) -> np.ndarray:
    """``a`` minus its mean over the standing samples (per column; NaN ignored)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column stays NaN
        return a - np.nanmean(a[standing], axis=0)


def _dilate(bad: np.ndarray, k: int) -> np.ndarray:
    if k <= 0 or not bad.any():
        return bad
    return np.convolve(bad.astype(float), np.ones(2 * k + 1), mode="same") > 0


@dataclass(frozen=True)
class Truth:
    """Vicon's angles and the marker-recomputed ones, both zeroed on standing, with the mask
    of the samples each angle is scored on."""

    time_s: np.ndarray
    #: joint → (N,3) flexion, adduction, internal rotation in our convention (NaN: none)
    vicon: dict[str, np.ndarray]
    markers: dict[str, np.ndarray]
    #: Vicon's own arrays, only signed and ordered like ours (:func:`vicon_as_given`)
    vicon_as_given: dict[str, np.ndarray]
    #: joint → (N,3) bool: the samples scored (inside the walk, clean by the rule)
    scored: dict[str, np.ndarray]
    #: joint → reason → (N,3) bool: the walk samples each reason rejected (before the margin)
    rejected: dict[str, dict[str, np.ndarray]]
    standing: np.ndarray
    walk: np.ndarray

    def truth(self, joint: str, column: int) -> tuple[np.ndarray, str]:
        """The truth series of one angle and its label (by :data:`CONFIRMATION`)."""
        kind = joint.split("_", 1)[1]
        how = CONFIRMATION[(kind, JOINT_ANGLE_NAMES[kind][column])]
        src = self.markers if how == "markers only" else self.vicon
        return src[joint][:, column], _TRUTH_LABEL[how]


def _present(v: Mapping[str, np.ndarray], names: Sequence[str]) -> np.ndarray:
    """Samples where every named marker is there (finite, not Vicon's all-zero gap)."""
    ok = np.ones(v["LASI"].shape[0], bool)
    for n in names:
        a = v[n]
        ok &= np.all(np.isfinite(a), axis=-1) & np.any(a != 0.0, axis=-1)
    return ok


def load_truth(root: Path | None = None) -> Truth:
    """The truth of every joint angle and its clean mask (the rule: module docstring)."""
    return truth_from_vicon(load_vicon(root))


def truth_from_vicon(v: Mapping[str, np.ndarray]) -> Truth:
    """:func:`load_truth` of the arrays of a Vicon file (:func:`load_vicon`)."""
    n = v["LASI"].shape[0]
    t = np.arange(n) / RATE_HZ
    standing, walk = _window(t, STANDING_S), _window(t, WALK_S)
    model, middle = vicon_angles(v)
    vic = {j: _zeroed(a, standing) for j, a in model.items()}
    mk = {j: _zeroed(a, standing) for j, a in marker_angles(v).items()}
    given = {j: _zeroed(a, standing) for j, a in vicon_as_given(v).items()}
    margin = round(CLEAN_MARGIN_S * RATE_HZ)
    scored: dict[str, np.ndarray] = {}
    rejected: dict[str, dict[str, np.ndarray]] = {}
    for side in _SIDES:
        S = side[0].upper()
        for kind in _CHAIN:
            j = f"{side}_{kind}"
            gap = ~_present(v, [m.format(S=S) for m in _JOINT_MARKERS[kind]])
            mask = np.zeros((n, 3), bool)
            why: dict[str, np.ndarray] = {}
            for c, angle in enumerate(JOINT_ANGLE_NAMES[kind]):
                how = CONFIRMATION[(kind, angle)]
                series = mk[j][:, c] if how == "markers only" else vic[j][:, c]
                step = np.abs(np.diff(series, prepend=series[:1]))
                with np.errstate(invalid="ignore"):
                    reasons = {
                        "gimbal": middle[j][:, c] > GIMBAL_LIMIT_DEG,
                        "wrap": (step > WRAP_DEG_PER_SAMPLE) | ~np.isfinite(series),
                        "marker gap": gap,
                        "disagrees with markers":
                            np.abs(vic[j][:, c] - mk[j][:, c]) > CLEAN_TOLERANCE_DEG
                            if how == "markers" else np.zeros(n, bool)}
                bad = _dilate(np.logical_or.reduce(list(reasons.values())), margin)
                mask[:, c] = walk & ~bad
                for r, b in reasons.items():
                    why.setdefault(r, np.zeros((n, 3), bool))[:, c] = walk & b
            scored[j] = mask
            rejected[j] = why
    return Truth(t, vic, mk, given, scored, rejected, standing, walk)


# ------------------------------------------------------------------------ the upload path

@dataclass(frozen=True)
class UploadRun:
    """The analysis of the upload and what the page reads of it."""

    analysis: Any  # fusion.Analysis
    report: dict[str, Any]
    filter_form: str
    angles: PageAngles


@dataclass(frozen=True)
class PageAngles:
    """Method → joint → (N, k) angles with their column names, as ``/series`` serves them."""

    time_s: np.ndarray
    series: dict[str, dict[str, tuple[tuple[str, ...], np.ndarray]]]


def server_filter_form() -> str:
    """The stage-1 form a server started in this environment uses (``GAITDASH_FILTER``)."""
    from app.settings import Settings

    return Settings.from_env(data_dir=Path(tempfile.gettempdir())).filter_form


def page_angles(analysis: Any) -> PageAngles:
    """What the page gets: the analysis through the stored ``.npz`` (float32) and the
    ``/series`` payload (rounded to 1e-3°) at full resolution (no decimation)."""
    from app.analysis_store import analysis_to_npz, load_npz
    from app.series import stored_series_payload

    stored = load_npz(analysis_to_npz(analysis))
    n = int(stored.time_s.size)
    series: dict[str, dict[str, tuple[tuple[str, ...], np.ndarray]]] = {}
    for method, (kind, _) in METHODS.items():
        payload = stored_series_payload(stored, kind, max_points=max(n, 10))
        series[method] = {
            name: (tuple(s["columns"]), np.array(
                [[np.nan if x is None else x for x in s["values"][c]] for c in s["columns"]],
                dtype=np.float64).T)
            for name, s in payload["series"].items()}
    return PageAngles(np.asarray(stored.time_s, dtype=np.float64), series)


def analysis_angles(analysis: Any) -> PageAngles:
    """The same methods straight from a :class:`fusion.Analysis` (no storage round trip)."""
    fields = {"joints": "joint_angles_deg", "hinge_knees": "constraint_knee_angles_deg",
              "constraint_knees": "constraint_knee_flexion_deg",
              "reference_joints": "reference_joint_angles_deg"}
    kinds = {j.name: j.kind for j in JOINTS}
    series: dict[str, dict[str, tuple[tuple[str, ...], np.ndarray]]] = {}
    for method, (kind, _) in METHODS.items():
        out = {}
        for name, a in getattr(analysis, fields[kind]).items():
            arr = np.asarray(a, dtype=np.float64)
            arr = arr[:, None] if arr.ndim == 1 else arr
            cols = ("flexion",) if arr.shape[1] == 1 else JOINT_ANGLE_NAMES[kinds[name]]
            out[name] = (tuple(cols), arr)
        series[method] = out
    return PageAngles(np.asarray(analysis.time_s, dtype=np.float64), series)


@lru_cache(maxsize=4)
def _upload(root: str, filter_form: str) -> UploadRun:
    from app.importers.registry import import_files
    from app.importers.session_format import export_session, import_session
    from fusion import FilterSettings, analyse_recording

    files = imu_files(Path(root))
    res = import_files(files, [f.name for f in files], options={"mapping": DEVICE_SEGMENTS})
    # the job analyses the stored session export, not the importer's object
    blob = export_session(res.recording, {"session_id": "bench", "source": res.format})
    recording = import_session(blob)[0]
    settings = FilterSettings.extended() if filter_form == "extended" else FilterSettings()
    strides = [(int(a), int(b)) for a, b in res.report.get("strides", [])]
    analysis = analyse_recording(recording, settings, calibrations={},
                                 strides=strides or None)
    return UploadRun(analysis, dict(res.report), filter_form, page_angles(analysis))


def upload_analysis(root: Path | None = None, filter_form: str | None = None) -> UploadRun:
    """The trial through the upload path (module docstring); computed once per process for a
    given folder and form (the files are immutable)."""
    form = server_filter_form() if filter_form is None else filter_form
    if form not in ("extended", "paper"):
        raise ValueError(f"filter form must be 'extended' or 'paper', not {form!r}")
    return _upload(str(neura_dir(root).resolve()), form)


# ----------------------------------------------------------------------------- evaluation

def _stats(est: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> dict[str, Any]:
    ok = mask & np.isfinite(est) & np.isfinite(ref)
    n = int(np.count_nonzero(ok))
    if n < 2:
        return {"rmse_deg": None, "r": None, "n": n}
    d = est[ok] - ref[ok]
    sd = float(np.std(est[ok])) * float(np.std(ref[ok]))
    r = float(np.corrcoef(est[ok], ref[ok])[0, 1]) if sd > 0 else None
    return {"rmse_deg": float(np.sqrt(np.mean(d ** 2))), "r": r, "n": n}


def evaluate(source: Any, truth: Truth | None = None) -> dict[str, Any]:
    """RMSE and correlation of every method's angles against the truth.

    ``source``: :class:`PageAngles` (what the page shows), an :class:`UploadRun`, or a
    :class:`fusion.Analysis`. Returns ``{joint: {angle: {"truth", "kept_share", "n_walk",
    "range_deg": [min, max], "methods": {method: {"rmse_deg", "r", "n", "coverage",
    "rmse_markers_deg", "drawn"}}}}}``; every series zeroed on standing first, RMSE None where
    fewer than two samples are left.
    """
    truth = load_truth() if truth is None else truth
    if isinstance(source, UploadRun):
        angles = source.angles
    elif isinstance(source, PageAngles):
        angles = source
    else:
        angles = analysis_angles(source)
    if angles.time_s.shape != truth.time_s.shape:
        raise ValueError(f"the estimate has {angles.time_s.size} samples, Vicon "
                         f"{truth.time_s.size}: not sample-for-sample")
    out: dict[str, Any] = {}
    n_walk = int(np.count_nonzero(truth.walk))
    for j in JOINTS:
        per_angle: dict[str, Any] = {}
        for c, angle in enumerate(JOINT_ANGLE_NAMES[j.kind]):
            ref, label = truth.truth(j.name, c)
            mask = truth.scored[j.name][:, c]
            markers = truth.markers[j.name][:, c]
            kept = ref[mask]
            row: dict[str, Any] = {
                "truth": label, "kept_share": float(np.count_nonzero(mask)) / n_walk,
                "n_walk": n_walk,
                "range_deg": [float(kept.min()), float(kept.max())] if kept.size else None,
                "methods": {}}
            for method, (_, drawn) in METHODS.items():
                got = angles.series.get(method, {}).get(j.name)
                if got is None or angle not in got[0]:
                    continue
                cols, arr = got
                est = _zeroed(arr[:, cols.index(angle)], truth.standing)
                st = _stats(est, ref, mask)
                st["coverage"] = (float(np.count_nonzero(np.isfinite(est[mask])))
                                  / max(1, int(np.count_nonzero(mask))))
                st["rmse_markers_deg"] = _stats(est, markers, truth.walk)["rmse_deg"]
                if c == 0:  # Vicon's own flexion, on the same samples (the hip's differs)
                    st["rmse_vicon_as_given_deg"] = _stats(
                        est, truth.vicon_as_given[j.name][:, 0], mask)["rmse_deg"]
                st["drawn"] = angle in drawn
                row["methods"][method] = st
            per_angle[angle] = row
        out[j.name] = per_angle
    return out


def knee_summary(ev: Mapping[str, Any]) -> dict[str, dict[str, float | None]]:
    """Per knee: the better of the 9-axis and magnetometer-free flexion RMSE, and the worst
    flexion line the page draws (the issue's 6° and 10°)."""
    out: dict[str, dict[str, float | None]] = {}
    for knee in ("left_knee", "right_knee"):
        methods = ev[knee]["flexion"]["methods"]

        def rmse(m: str, methods: Mapping[str, Any] = methods) -> float:
            v = methods.get(m, {}).get("rmse_deg")
            return float("inf") if v is None else float(v)

        drawn = [rmse(m) for m, s in methods.items() if s["drawn"]]
        out[knee] = {"better_of_9axis_and_no_mag_deg": min(rmse("9-axis"),
                                                           rmse("no magnetometer")),
                     "worst_drawn_flexion_deg": max(drawn) if drawn else None}
    return out


# --------------------------------------------------------------------------- conventions

def conventions(root: Path | None = None) -> dict[str, Any]:
    """The evidence behind the Vicon conventions: how exactly each joint array is the X-Y-Z
    Cardan angle of its segments, the segment axes against the markers, the standing offsets
    of Vicon's arrays, how far the planar flexion is from Vicon's own, the signs against the
    marker-recomputed angles, and what the clean rule rejected."""
    v = load_vicon(root)
    truth = load_truth(root)
    walk, standing = truth.walk, truth.standing
    out: dict[str, Any] = {"cardan_xyz_residual_deg": {}, "standing_offset_xyz_deg": {},
                           "max_abs_middle_xyz_walk_deg": {}, "segment_axes": {},
                           "planar_vs_as_given_flexion_rmse_deg": {},
                           "flexion_vs_markers": {}, "rejected_share": {}}
    for side in _SIDES:
        S = side[0].upper()
        for kind, (prox, dist) in _CHAIN.items():
            j = f"{side}_{kind}"
            a = v[_VICON_JOINT[kind].format(S=S)]
            a = a[:, None] if a.ndim == 1 else a
            rel = _relative(_vicon_segment_dcm(v, _VICON_SEGMENT[prox].format(S=S)),
                            _vicon_segment_dcm(v, _VICON_SEGMENT[dist].format(S=S)))
            d = _cardan(rel, "XYZ")[:, : a.shape[1]] - a
            d = (d + 180.0) % 360.0 - 180.0
            offset = np.median(d, axis=0)
            out["cardan_xyz_residual_deg"][j] = {
                "constant_offset_deg": [round(float(x), 2) for x in offset],
                "max_abs_residual_deg": float(np.max(np.abs(d - offset)))}
            out["standing_offset_xyz_deg"][j] = [round(float(x), 1)
                                                 for x in a[standing].mean(axis=0)]
            if a.shape[1] == 3:
                out["max_abs_middle_xyz_walk_deg"][j] = round(float(
                    np.max(np.abs(a[walk, 1]))), 1)
            d = truth.vicon[j][walk, 0] - truth.vicon_as_given[j][walk, 0]
            out["planar_vs_as_given_flexion_rmse_deg"][j] = float(np.sqrt(np.mean(d ** 2)))
    # segment axes: mean direction of anatomical vectors in the Vicon segment frames
    probes = {"Root": ("RASI-LASI", v["RASI"] - v["LASI"]),
              "L_Femur": ("LKJC→LHJC", v["LHJC"] - v["LKJC"]),
              "R_Femur": ("RKJC→RHJC", v["RHJC"] - v["RKJC"]),
              "L_Foot": ("LHEE→LTOE", v["LTOE"] - v["LHEE"]),
              "R_Foot": ("RHEE→RTOE", v["RTOE"] - v["RHEE"])}
    for seg, (label, vec) in probes.items():
        local = np.einsum("nji,nj->ni", _vicon_segment_dcm(v, seg), _unit(vec))
        out["segment_axes"][f"{seg}: {label}"] = [round(float(x), 3) for x in local.mean(0)]
    n_walk = max(1, int(np.count_nonzero(walk)))
    for j in truth.vicon:
        for name, vic in (("as given", truth.vicon_as_given[j][:, 0]),
                          ("planar", truth.vicon[j][:, 0])):
            mk = truth.markers[j][:, 0]
            ok = walk & np.isfinite(vic) & np.isfinite(mk)
            out["flexion_vs_markers"].setdefault(j, {})[name] = {
                "r": float(np.corrcoef(vic[ok], mk[ok])[0, 1]),
                "rmse_deg": float(np.sqrt(np.mean((vic[ok] - mk[ok]) ** 2)))}
        out["rejected_share"][j] = {
            reason: [round(float(np.count_nonzero(m[:, c])) / n_walk, 3) for c in range(3)]
            for reason, m in truth.rejected[j].items()}
    return out


# --------------------------------------------------------------------------------- output

def _cell(x: float | None, fmt: str) -> str:
    return f"{x:{fmt}}" if x is not None and np.isfinite(x) else "—"


def format_table(ev: Mapping[str, Any], *, filter_form: str = "") -> str:
    head = (f"{'joint':11s} {'angle':17s} {'truth':14s} {'kept':>5s} {'Vicon range':>13s}  "
            f"{'method':15s} {'RMSE':>6s} {'r':>5s} {'mrkRMSE':>7s}")
    lines = [f"neura-walk {TRIAL}: joint angles vs Vicon over {WALK_S[0]}–{WALK_S[1]} s, all "
             f"zeroed on {STANDING_S[0]}–{STANDING_S[1]} s (deg); upload path, "
             f"{filter_form or 'server default'} form",
             "RMSE/r: against the truth on the kept samples; mrkRMSE: against the "
             "marker-recomputed angle over the whole walk; * = a line the page draws",
             head, "-" * len(head)]
    for joint, per_angle in ev.items():
        for angle, row in per_angle.items():
            rng = row["range_deg"]
            rng_txt = f"{rng[0]:+.0f}..{rng[1]:+.0f}" if rng else "—"
            first = True
            for method, s in row["methods"].items():
                left = (f"{joint:11s} {angle:17s} {row['truth']:14s} "
                        f"{100 * row['kept_share']:4.0f}% {rng_txt:>13s}") if first else \
                    " " * 64
                first = False
                mark = "*" if s["drawn"] else " "
                lines.append(f"{left}  {mark}{method:14s} {_cell(s['rmse_deg'], '6.1f')} "
                             f"{_cell(s['r'], '5.2f')} {_cell(s['rmse_markers_deg'], '7.1f')}")
    summary = knee_summary(ev)
    lines.append("")
    for knee, s in summary.items():
        lines.append(f"{knee}: better of 9-axis and no-magnetometer flexion "
                     f"{_cell(s['better_of_9axis_and_no_mag_deg'], '.1f')}° (issue: ≤ 6°); "
                     f"worst flexion line drawn {_cell(s['worst_drawn_flexion_deg'], '.1f')}° "
                     "(≤ 10°)")
    return "\n".join(lines)


def format_conventions(c: Mapping[str, Any]) -> str:
    lines = ["Vicon joint arrays = intrinsic X-Y-Z Cardan angles of R_proxᵀ·R_dist "
             "(segments: helical vectors, deg):"]
    for j, r in c["cardan_xyz_residual_deg"].items():
        lines.append(f"  {j:12s} constant offset {r['constant_offset_deg']}, max |residual| "
                     f"{r['max_abs_residual_deg']:.3f}°")
    lines.append("Vicon's arrays at standing (x, y, z; deg) and max |y| (the middle angle) "
                 "in the walk:")
    lines += [f"  {j:12s} {off}" + (f"  max |y| {c['max_abs_middle_xyz_walk_deg'][j]}"
                                    if j in c["max_abs_middle_xyz_walk_deg"] else "")
              for j, off in c["standing_offset_xyz_deg"].items()]
    lines.append("Planar flexion of Vicon's segments vs Vicon's own x (walk, zeroed, RMSE):")
    lines += [f"  {j:12s} {r:.2f}°" for j, r in c["planar_vs_as_given_flexion_rmse_deg"].items()]
    lines.append("Vicon segment axes (mean unit vector in segment x, y, z):")
    lines += [f"  {k:22s} {val}" for k, val in c["segment_axes"].items()]
    lines.append("Vicon flexion in our convention vs the marker-recomputed one (walk, zeroed):")
    lines += [f"  {j:12s} " + "; ".join(f"{k}: r {r['r']:+.3f} RMSE {r['rmse_deg']:.1f}°"
                                        for k, r in per.items())
              for j, per in c["flexion_vs_markers"].items()]
    lines.append("Share of the walk rejected per reason (flexion, adduction, rotation), before "
                 f"the ±{CLEAN_MARGIN_S} s margin:")
    for j, reasons in c["rejected_share"].items():
        lines.append(f"  {j:12s} " + "; ".join(f"{r} {v}" for r, v in reasons.items()))
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench.neura_walk", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print the evaluation as JSON")
    p.add_argument("--conventions", action="store_true",
                   help="also print the evidence for the Vicon conventions")
    p.add_argument("--filter", choices=["extended", "paper"],
                   help="stage-1 form (default: the server's, GAITDASH_FILTER)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not available():
        print(f"neura-walk not found under {neura_dir()} (set GAITDASH_SHARED)",
              file=sys.stderr)
        return 2
    run = upload_analysis(filter_form=args.filter)
    truth = load_truth()
    ev = evaluate(run, truth)
    conv = conventions() if args.conventions else None
    if args.json:
        doc: dict[str, Any] = {"trial": TRIAL, "filter_form": run.filter_form,
                               "standing_s": list(STANDING_S), "walk_s": list(WALK_S),
                               "joints": ev, "knees": knee_summary(ev),
                               "importer_warnings": list(run.report.get("warnings", []))}
        if conv is not None:
            doc["conventions"] = conv
        print(json.dumps(doc, indent=1))
        return 0
    print(format_table(ev, filter_form=run.filter_form))
    for w in run.report.get("warnings", []):
        print(f"importer: {w}")
    if conv is not None:
        print()
        print(format_conventions(conv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
