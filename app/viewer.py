"""The 3D leg-and-pelvis view: one viser server per viewer, bound to (principal, session).

viser is not an ASGI app: a ``ViserServer`` runs its own thread and port, checks neither users
nor Origin, and broadcasts its scene to every connection. So each open viewer (one browser
tab's 3D view of one session) gets a server of its own on 127.0.0.1 and an ephemeral port; the
only way in is the FastAPI proxy (``app.routers.viewer``), which checks the principal and the
Origin first. Nothing of one patient is ever on a scene another viewer can reach.

The scene: ground grid, the body of :mod:`fusion.skeleton` (pelvis, per side thigh, shank,
foot; left blue, right red, as everywhere on the page), and toggles for the reference "ghost"
(the DMP or vendor orientation, translucent), each module's sensor axes, and the Eq. 11
trajectories anchored at each segment's standing joint and scaled by its length.
"""

from __future__ import annotations

import logging
import math
import secrets
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fusion.conventions import SEGMENTS
from fusion.rotations import FloatArray, quat_multiply, rotate
from fusion.skeleton import BodyDimensions, facing_correction, pose_body

__all__ = ["COLOURS", "RecordedPoses", "Viewer", "ViewerHub", "ViewerLimitError",
           "build_playback_html"]

log = logging.getLogger("gaitdash.viewer")

#: one palette for the whole page (static/app.css uses the same): left, right, pelvis
COLOURS: dict[str, tuple[int, int, int]] = {"left": (0x2B, 0x6C, 0xB0),
                                            "right": (0xC5, 0x30, 0x30),
                                            "pelvis": (0x4A, 0x55, 0x68)}
GHOST_OPACITY = 0.3
TRAIL_POINTS = 1500
IDLE_CLOSE_S = 120.0       # a viewer nobody is connected to is closed after this
NEVER_CONNECTED_S = 60.0   # …or after this when its page never came


def _colour(segment: str) -> tuple[int, int, int]:
    return COLOURS[segment.split("_", 1)[0] if "_" in segment else "pelvis"]


@dataclass(frozen=True)
class RecordedPoses:
    """What a recorded session's viewer shows: per-sample orientations of one analysis."""

    time_s: FloatArray
    segment_quat: Mapping[str, FloatArray]
    sensor_quat: Mapping[str, FloatArray] = field(default_factory=dict)
    reference_segment_quat: Mapping[str, FloatArray] = field(default_factory=dict)
    trajectories: Mapping[str, FloatArray] = field(default_factory=dict)

    def index(self, t: float) -> int:
        """The sample nearest to ``t`` (clamped to the recording)."""
        ts = self.time_s
        i = int(np.clip(np.searchsorted(ts, t), 1, len(ts) - 1)) if len(ts) > 1 else 0
        return i - 1 if len(ts) > 1 and t - ts[i - 1] < ts[i] - t else i

    @classmethod
    def from_groups(cls, time_s: FloatArray, groups: Mapping[str, Mapping[str, FloatArray]]
                    ) -> RecordedPoses:
        # the arrays themselves, held for the viewer's life: a stored analysis's groups read
        # from the file when asked (app.analysis_store.open_npz), not once per pose
        def held(g: str) -> dict[str, FloatArray]:
            return dict(groups.get(g, {}))

        return cls(time_s, held("segment_quat"), held("sensor_quat"),
                   held("reference_segment_quat"), held("trajectories"))


class BodyScene:
    """The nodes of one body on one viser scene, posed from segment orientations."""

    def __init__(self, scene: Any, prefix: str, dims: BodyDimensions, *,
                 opacity: float | None = None, visible: bool = True) -> None:
        self.dims = dims
        self._visible = visible
        self.frames: dict[str, Any] = {}
        for seg in SEGMENTS:
            frame = scene.add_frame(f"{prefix}/{seg}", show_axes=False, visible=visible)
            offset, size = dims.box(seg)
            scene.add_box(f"{prefix}/{seg}/box", color=_colour(seg), dimensions=tuple(size),
                          position=tuple(offset), opacity=opacity,
                          cast_shadow=opacity is None)
            self.frames[seg] = frame

    def pose(self, q_segments: Mapping[str, FloatArray], facing: FloatArray) -> None:
        poses = pose_body(q_segments, self.dims, facing)
        for seg, frame in self.frames.items():
            p = poses.get(seg)
            ok = p is not None and np.all(np.isfinite(p.position)) and \
                np.all(np.isfinite(p.quat))
            if p is not None and ok:
                frame.position = p.position[0]
                frame.wxyz = p.quat[0]
            if frame.visible != bool(ok) and self.visible:
                frame.visible = bool(ok)

    @property
    def visible(self) -> bool:
        return self._visible

    @visible.setter
    def visible(self, on: bool) -> None:
        self._visible = on
        for frame in self.frames.values():
            frame.visible = on


class Viewer:
    """One viser server showing one session to one principal.

    ``show_time`` poses the model at a time of a recorded session; a live viewer is posed by
    :meth:`show_live` from the live state. All scene updates are batched (``atomic``) so the
    client never draws half a pose.
    """

    def __init__(self, principal_id: str, session_id: str, *, height_m: float | None,
                 poses: RecordedPoses | None = None, live: bool = False,
                 credential_id: str = "") -> None:
        import rich
        import viser

        # viser prints a banner with its address on every start and a line on every stop,
        # whatever ``verbose`` says; the server's log says what matters. (gaitdash itself
        # does not print with rich.)
        rich.get_console().quiet = True

        self.id = secrets.token_urlsafe(16)  # 128 bits: the URL names the viewer
        self.principal_id = principal_id
        self.credential_id = credential_id  # revoking it closes this viewer
        self.session_id = session_id
        self.live = live
        self.poses = poses
        self.created = time.monotonic()
        self.last_seen = self.created
        self.connections = 0
        self.ever_connected = False
        #: the page's WebSockets attached to this viewer (its proxied scene and its control),
        #: so closing it for a reason (a withdrawn grant) can say so to the page first
        self.sockets: set[Any] = set()
        self.closed = False
        self.t = 0.0
        self._lock = threading.Lock()
        self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.port = int(self.server.get_port())
        self.dims = BodyDimensions.from_height(height_m)
        self.facing = np.array([1.0, 0.0, 0.0, 0.0])
        self._build()

    def _build(self) -> None:
        srv = self.server
        srv.gui.configure_theme(show_logo=False, show_share_button=False)
        srv.gui.main_panel.minimize()  # its panel would cover half the model in the page
        srv.scene.set_up_direction("+z")
        # front-right, a little above the hips: the sagittal swing and both legs in view
        h = self.dims.hip_height_m
        srv.initial_camera.position = (1.75 * h, -1.05 * h, 0.95 * h)
        srv.initial_camera.look_at = (0.0, 0.0, 0.62 * h)
        srv.initial_camera.fov = np.radians(55.0)  # viser's 75° leaves the body small
        srv.scene.add_grid("/ground", width=4.0, height=4.0, plane="xy", cell_size=0.25,
                           section_size=1.0)
        srv.scene.add_frame("/earth", axes_length=0.25, axes_radius=0.006)
        # a live body appears with the first aligned pose: before it, the segments' frames
        # would lie at the origin in their unaligned (identity) orientation
        self.body = BodyScene(srv.scene, "/body", self.dims, visible=not self.live)
        have_ref = bool(self.poses and self.poses.reference_segment_quat)
        self.ghost = BodyScene(srv.scene, "/ghost", self.dims, opacity=GHOST_OPACITY,
                               visible=False) if have_ref else None
        self.axes = {seg: srv.scene.add_frame(f"/axes/{seg}", axes_length=0.12,
                                              axes_radius=0.006, visible=False)
                     for seg in SEGMENTS}
        self._axes_on = False
        self.trails: list[Any] = []
        if self.poses is not None:
            q_pelvis = self.poses.segment_quat.get("pelvis")
            if q_pelvis is not None:
                self.facing = facing_correction(q_pelvis)
            self._add_trails()
            self.show_time(float(self.poses.time_s[0]) if len(self.poses.time_s) else 0.0)

    def _add_trails(self) -> None:
        """Eq. 11 paths, anchored at each segment's proximal joint standing and scaled by
        the segment's length so that they read as the limb's paths."""
        assert self.poses is not None
        first = {s: q[:1] for s, q in self.poses.segment_quat.items()}
        stand = pose_body(first, self.dims, self.facing)
        scale = {"pelvis": 0.1 * self.dims.height_m, "thigh": self.dims.thigh_m,
                 "shank": self.dims.shank_m, "foot": self.dims.foot_length_m}
        for seg, traj in self.poses.trajectories.items():
            if seg not in stand:
                continue
            pick = np.linspace(0, len(traj) - 1, min(TRAIL_POINTS, len(traj))).astype(int)
            pts = rotate(self.facing, np.asarray(traj, float)[pick])
            pts = stand[seg].position[0] + scale[seg.rsplit("_", 1)[-1]] * pts
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            if len(pts) < 2:
                continue
            segs = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
            self.trails.append(self.server.scene.add_line_segments(
                f"/trails/{seg}", segs, colors=_colour(seg), thickness=0.004, visible=False))

    def show_time(self, t: float) -> float:
        """Pose everything at the sample nearest ``t``; returns that sample's time."""
        if self.poses is None or not len(self.poses.time_s):
            return t
        i = self.poses.index(t)
        with self._lock, self.server.atomic():
            self.body.pose({s: q[i] for s, q in self.poses.segment_quat.items()}, self.facing)
            if self.ghost is not None and self.ghost.visible:
                self.ghost.pose({s: q[i] for s, q in self.poses.reference_segment_quat.items()},
                                self.facing)
            if self._axes_on:
                self._pose_axes({s: q[i] for s, q in self.poses.sensor_quat.items()})
        self.t = float(self.poses.time_s[i])
        return self.t

    def show_live(self, segments: Mapping[str, list[float]],
                  sensors: Mapping[str, list[float]]) -> None:
        """Pose the model from one live state (segment and sensor quaternions)."""
        q = {s: np.asarray(v, float) for s, v in segments.items() if len(v) == 4}
        if not q:
            return
        if self.facing[0] == 1.0 and "pelvis" in q:
            self.facing = facing_correction(q["pelvis"])
        with self._lock, self.server.atomic():
            self.body.pose(q, self.facing)
            if not self.body.visible:
                self.body.visible = True
            if self._axes_on:
                self._pose_axes({s: np.asarray(v, float) for s, v in sensors.items()})

    def _pose_axes(self, q_sensors: Mapping[str, FloatArray]) -> None:
        """Sensor axes at the middle of each segment's box, turned by the module's own
        orientation (so a loose or rotated mounting is visible against the segment)."""
        for seg, frame in self.axes.items():
            body = self.body.frames[seg]
            q = q_sensors.get(seg)
            if q is None or not np.all(np.isfinite(q)):
                continue
            offset, _ = self.dims.box(seg)
            frame.position = np.asarray(body.position) + rotate(np.asarray(body.wxyz), offset)
            frame.wxyz = quat_multiply(self.facing, q)

    def set_toggles(self, *, ghost: bool | None = None, axes: bool | None = None,
                    trails: bool | None = None) -> None:
        with self._lock:
            if ghost is not None and self.ghost is not None:
                self.ghost.visible = ghost
            if axes is not None:
                self._axes_on = axes
                for frame in self.axes.values():
                    frame.visible = axes
            if trails is not None:
                for trail in self.trails:
                    trail.visible = trails
        if self.poses is not None:
            self.show_time(self.t)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.server.stop()


class ViewerLimitError(RuntimeError):
    """A principal holds as many viewers as it may, none of which may be closed for a new one
    (all still opening, or opened and not yet reached by their page)."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class ViewerHub:
    """The open viewers of this process, each bound to one principal and one session.

    A viewer nobody is connected to closes after ``IDLE_CLOSE_S``; a principal may hold at
    most ``per_principal`` (a viser server is a thread and a port), counting the ones still
    being started. A live viewer is posed by one background thread from the live manager's
    newest state.
    """

    def __init__(self, per_principal: int = 8,
                 live_state: Callable[[], Any] | None = None) -> None:
        self._lock = threading.Lock()
        self._viewers: dict[str, Viewer] = {}
        #: per principal, how many viewers are being started (slots reserved, no server
        #: yet): counted against the cap, so concurrent opens cannot overshoot it
        self._opening: dict[str, int] = {}
        self.per_principal = per_principal
        self._live_state = live_state
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="viewer-hub", daemon=True)
        self._thread.start()

    def open(self, viewer_factory: Callable[[], Viewer], principal_id: str) -> Viewer:
        """A new viewer from ``viewer_factory`` for ``principal_id``, its slot reserved under
        the lock before its server starts. At the cap, the principal's least recently seen
        viewer that its page has reached goes (a tab left open elsewhere); if there is none —
        every slot is opening or waiting for its page — :class:`ViewerLimitError`."""
        evicted = self._reserve(principal_id)
        started = False
        try:
            if evicted is not None:
                evicted.close()
            viewer = viewer_factory()
            started = True
        finally:
            with self._lock:
                self._opening[principal_id] -= 1
                if not self._opening[principal_id]:
                    del self._opening[principal_id]
                if started:
                    self._viewers[viewer.id] = viewer
        return viewer

    def _reserve(self, principal_id: str) -> Viewer | None:
        """Reserve one of ``principal_id``'s slots; the viewer to close for it, if any."""
        now = time.monotonic()
        with self._lock:
            mine = [v for v in self._viewers.values() if v.principal_id == principal_id]
            opening = self._opening.get(principal_id, 0)
            evicted = None
            if len(mine) + opening >= self.per_principal:
                reached = [v for v in mine if v.ever_connected]
                if not reached:
                    # a slot frees when a waiting viewer's page connects (it may then go) or
                    # when the reaper closes it for never having been reached
                    waits = [v.created + NEVER_CONNECTED_S - now for v in mine] + \
                        [NEVER_CONNECTED_S] * opening
                    raise ViewerLimitError(
                        f"at most {self.per_principal} 3D views may be open at once for one "
                        f"account or review link, and all {self.per_principal} are opening or "
                        "waiting for their page: close one (another tab's) and try again",
                        retry_after_s=max(1, math.ceil(min(waits)) + 1))
                evicted = min(reached, key=lambda v: v.last_seen)
                del self._viewers[evicted.id]
            self._opening[principal_id] = opening + 1
        return evicted

    def get(self, viewer_id: str) -> Viewer | None:
        with self._lock:
            return self._viewers.get(viewer_id)

    def of_session(self, session_id: str) -> list[Viewer]:
        with self._lock:
            return [v for v in self._viewers.values() if v.session_id == session_id]

    def where(self, condition: Callable[[Viewer], bool]) -> list[Viewer]:
        with self._lock:
            return [v for v in self._viewers.values() if condition(v)]

    def close_where(self, condition: Callable[[Viewer], bool]) -> int:
        """Close every viewer meeting ``condition`` (a revoked credential's, a withdrawn
        grant's); how many were closed."""
        with self._lock:
            doomed = [v.id for v in self._viewers.values() if condition(v)]
        return sum(self.close(vid) for vid in doomed)

    def credentials(self) -> set[str]:
        with self._lock:
            return {v.credential_id for v in self._viewers.values() if v.credential_id}

    def close(self, viewer_id: str) -> bool:
        with self._lock:
            viewer = self._viewers.pop(viewer_id, None)
        if viewer is None:
            return False
        viewer.close()
        return True

    def close_all(self) -> None:
        self._stop.set()
        for vid in list(self._viewers):
            self.close(vid)

    def __len__(self) -> int:
        return len(self._viewers)

    def _run(self) -> None:
        """Reap idle viewers; pose live viewers at up to 60 Hz from the newest state."""
        last_tick = -1
        last_reap = 0.0
        while not self._stop.wait(1 / 60):
            now = time.monotonic()
            if now - last_reap > 1.0:
                last_reap = now
                self._reap(now)
            with self._lock:
                live = [v for v in self._viewers.values() if v.live]
            if not live or self._live_state is None:  # nothing to pose: read no state
                continue
            snap = self._live_state()
            if snap is None or snap.tick == last_tick:
                continue
            last_tick = snap.tick
            for viewer in (v for v in live if v.session_id == snap.session_id):
                try:
                    viewer.show_live(snap.segments, snap.sensors)
                except Exception:  # one viewer's failure must not stop the others
                    log.exception("live viewer %s", viewer.id)

    def _reap(self, now: float) -> None:
        with self._lock:
            idle = [v.id for v in self._viewers.values() if v.connections == 0 and (
                now - v.last_seen > IDLE_CLOSE_S
                or (not v.ever_connected and now - v.created > NEVER_CONNECTED_S))]
        for vid in idle:
            log.info("closing idle viewer %s", vid)
            self.close(vid)


def build_playback_html(poses: RecordedPoses, height_m: float | None, *,
                        fps: float = 25.0, title: str = "gaitdash playback") -> str:
    """A standalone HTML file that plays the session's 3D model offline (viser's scene
    serializer with its client embedded): for sending to a colleague. The body is sampled at
    ``fps``; the ghost is included when the recording has a reference."""
    viewer = Viewer("export", "export", height_m=height_m, poses=poses)
    try:
        serializer = viewer.server.get_scene_serializer()
        if viewer.ghost is not None:
            viewer.set_toggles(ghost=True)
        ts = poses.time_s
        frames = np.arange(float(ts[0]), float(ts[-1]) + 1e-9, 1.0 / fps)
        for t in frames:
            viewer.show_time(float(t))
            serializer.insert_sleep(1.0 / fps)
        html = str(serializer.as_html())
    finally:
        viewer.close()
    return html.replace("<title>Viser</title>", f"<title>{title}</title>", 1)
