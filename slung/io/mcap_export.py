"""A trajectory file as an MCAP recording for Foxglove (``slung export --format mcap``).

Written with the ``foxglove-sdk`` package (Foxglove's protobuf schemas; checked with
foxglove-sdk 0.30.3, read back with mcap 1.6.0). Log times and message timestamps are the
plan time (``t`` seconds -> ``round(t * 1e9)`` ns since 0), one message per CSV row on the
per-sample topics. Frame ``world`` is the plan's inertial frame (z up).

=================== ================ ======= =============================================
topic               schema           count   content
=================== ================ ======= =============================================
``/tf``             FrameTransforms  N       world -> ``load`` (x_L), world -> ``quadrotor``
                                             (x_Q and the attitude R)
``/scene``          SceneUpdate      N       entities ``quadrotor`` (body box + thrust
                                             arrow, posed by R), ``cable`` (line x_Q to
                                             x_L), ``load`` (sphere)
``/scene/static``   SceneUpdate      1       at t = 0, no lifetime limit: ``waypoints``
                                             (spheres + labels) and ``obstacles`` (spheres
                                             of the sidecar radius)
``/paths``          PosesInFrame     2       at t = 0: the planned quadrotor path (poses with
                                             attitude) first, then the load path
``/plot/thrust``    slung.Thrust     N       ``f`` and the thrust limits (N)
``/plot/tension``   slung.Tension    N       ``tension`` and ``tension_min`` (N)
``/plot/rotors``    slung.Rotor*     N       ``rotor_1..rotor_4`` and the rotor limits (N);
                                             only when the CSV has the rotor columns
=================== ================ ======= =============================================

The ``/plot`` topics are JSON with a JSON schema (``slung.Thrust``, ``slung.Tension``,
``slung.RotorThrusts``: every field a number). They carry the limits of the sidecar
(``limits``: ``thrust_min``, ``thrust_max``, ``tension_min``, ``rotor_thrust_min``,
``rotor_thrust_max``) and, when the sidecar has them, the planner's reserved bounds
(``enforced_limits``: ``thrust_lower``, ``thrust_upper``) as constant fields, so a Plot
panel draws them as lines next to the signal.
The whole sidecar JSON is also stored as the MCAP metadata record ``slung.sidecar`` (key
``json``).
"""

from __future__ import annotations

import json

import numpy as np

from dynamics.errors import import_optional

from .atomic import write_atomically
from .csv_format import sidecar_text

__all__ = ["write_mcap", "TOPICS", "WORLD"]

WORLD = "world"
#: Every topic that :func:`write_mcap` may write, in order.
TOPICS = ("/tf", "/scene", "/scene/static", "/paths", "/plot/thrust", "/plot/tension",
          "/plot/rotors")
ROTOR_COLUMNS = ("rotor_1", "rotor_2", "rotor_3", "rotor_4")
_THRUST_LIMITS = (("limits", "thrust_min"), ("limits", "thrust_max"),
                  ("enforced_limits", "thrust_lower"), ("enforced_limits", "thrust_upper"))
_ROTOR_LIMITS = (("limits", "rotor_thrust_min"), ("limits", "rotor_thrust_max"))
QUAD_SIZE = (0.34, 0.34, 0.06)   # m: drawn body box (arm span 2 x 0.17 m)
LOAD_DIAMETER = 0.08             # m


def _messages():
    import_optional("foxglove", "foxglove-sdk", "--format mcap")
    try:
        import foxglove.messages as m  # foxglove-sdk >= 0.16
    except ImportError:                   # pragma: no cover - older SDKs
        import foxglove.schemas as m
    return m


def _limits(sidecar, keys) -> dict:
    out = {}
    for section, key in keys:
        v = (sidecar.get(section) or {}).get(key) if isinstance(sidecar, dict) else None
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out[key] = float(v)
    return out


def _json_channel(foxglove, ctx, topic: str, name: str, fields):
    """A JSON channel with a named JSON schema (every field a number)."""
    schema = {"type": "object", "properties": {k: {"type": "number"} for k in fields}}
    return foxglove.Channel(topic, context=ctx, message_encoding="json",
                            schema=foxglove.Schema(name=name, encoding="jsonschema",
                                                   data=json.dumps(schema).encode("utf-8")))


def write_mcap(trajectory_file, path) -> str:
    """Write a :class:`~slung.io.csv_format.TrajectoryFile` as MCAP to ``path``, atomically.

    Returns ``path``.
    """
    m = _messages()
    import foxglove
    from foxglove import channels as ch
    from scipy.spatial.transform import Rotation

    s = trajectory_file.samples
    sidecar = trajectory_file.sidecar
    t = np.asarray(s["t"], dtype=float)
    ns = np.round(t * 1e9).astype(np.int64)
    xL, xQ, R = np.asarray(s["xL"]), np.asarray(s["xQ"]), np.asarray(s["R"])
    quat = Rotation.from_matrix(R).as_quat()          # (x, y, z, w)
    have_rotors = all(c in s for c in ROTOR_COLUMNS)

    def vec(p):
        return m.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))

    def rot(qq=(0.0, 0.0, 0.0, 1.0)):
        return m.Quaternion(x=float(qq[0]), y=float(qq[1]), z=float(qq[2]), w=float(qq[3]))

    def pose(p, qq=(0.0, 0.0, 0.0, 1.0)):
        return m.Pose(position=vec(p), orientation=rot(qq))

    def stamp(n):
        return m.Timestamp(int(n) // 1_000_000_000, int(n) % 1_000_000_000)

    def color(r, g, b, a=1.0):
        return m.Color(r=r, g=g, b=b, a=a)

    def write(tmp: str) -> None:
        ctx = foxglove.Context()
        with foxglove.open_mcap(tmp, allow_overwrite=True, context=ctx) as writer:
            writer.write_metadata("slung.sidecar", {"json": sidecar_text(sidecar)})
            tf = ch.FrameTransformsChannel("/tf", context=ctx)
            scene = ch.SceneUpdateChannel("/scene", context=ctx)
            static = ch.SceneUpdateChannel("/scene/static", context=ctx)
            paths = ch.PosesInFrameChannel("/paths", context=ctx)
            thrust_lim = _limits(sidecar, _THRUST_LIMITS)
            tension_lim = _limits(sidecar, (("limits", "tension_min"),))
            rotor_lim = _limits(sidecar, _ROTOR_LIMITS)
            plots = [(_json_channel(foxglove, ctx, "/plot/thrust", "slung.Thrust",
                                    ["f", *thrust_lim]),
                      lambda i: {"f": float(s["f"][i]), **thrust_lim}),
                     (_json_channel(foxglove, ctx, "/plot/tension", "slung.Tension",
                                    ["tension", *tension_lim]),
                      lambda i: {"tension": float(s["tension"][i]), **tension_lim})]
            if have_rotors:
                plots.append((_json_channel(foxglove, ctx, "/plot/rotors", "slung.RotorThrusts",
                                            [*ROTOR_COLUMNS, *rotor_lim]),
                              lambda i: {**{c: float(s[c][i]) for c in ROTOR_COLUMNS},
                                         **rotor_lim}))

            t0 = stamp(ns[0])
            static.log(m.SceneUpdate(entities=_static_entities(m, sidecar, t0, pose, color)),
                       log_time=int(ns[0]))
            paths.log(m.PosesInFrame(timestamp=t0, frame_id=WORLD,
                                     poses=[pose(p, qq) for p, qq in zip(xQ, quat)]),
                      log_time=int(ns[0]))
            paths.log(m.PosesInFrame(timestamp=t0, frame_id=WORLD,
                                     poses=[pose(p) for p in xL]), log_time=int(ns[0]))
            b3 = R[:, :, 2]
            for i, n in enumerate(ns):
                n = int(n)
                ts = stamp(n)
                tf.log(m.FrameTransforms(transforms=[
                    m.FrameTransform(timestamp=ts, parent_frame_id=WORLD, child_frame_id="load",
                                     translation=vec(xL[i]), rotation=rot()),
                    m.FrameTransform(timestamp=ts, parent_frame_id=WORLD,
                                     child_frame_id="quadrotor", translation=vec(xQ[i]),
                                     rotation=rot(quat[i]))]), log_time=n)
                scene.log(m.SceneUpdate(entities=[
                    m.SceneEntity(timestamp=ts, frame_id=WORLD, id="quadrotor", cubes=[
                        m.CubePrimitive(pose=pose(xQ[i], quat[i]), size=vec(QUAD_SIZE),
                                        color=color(0.2, 0.4, 0.9))],
                        arrows=[m.ArrowPrimitive(
                            pose=pose(xQ[i], _arrow_quat(b3[i])), shaft_length=0.25,
                            shaft_diameter=0.02, head_length=0.08, head_diameter=0.05,
                            color=color(0.9, 0.5, 0.1))]),
                    m.SceneEntity(timestamp=ts, frame_id=WORLD, id="cable", lines=[
                        m.LinePrimitive(thickness=0.01, points=[
                            m.Point3(x=float(a), y=float(b), z=float(c))
                            for a, b, c in (xQ[i], xL[i])], color=color(0.1, 0.1, 0.1))]),
                    m.SceneEntity(timestamp=ts, frame_id=WORLD, id="load", spheres=[
                        m.SpherePrimitive(pose=pose(xL[i]), size=vec([LOAD_DIAMETER] * 3),
                                          color=color(0.85, 0.15, 0.15))])]), log_time=n)
                for channel, message in plots:
                    channel.log(message(i), log_time=n)

    return write_atomically(path, write)


def _arrow_quat(b3) -> np.ndarray:
    """Quaternion (x, y, z, w) turning +x (Foxglove's arrow axis) onto the thrust axis b3."""
    x = np.array([1.0, 0.0, 0.0])
    b3 = np.asarray(b3, dtype=float) / np.linalg.norm(b3)
    c = float(np.dot(x, b3))
    if c < -1.0 + 1e-12:
        return np.array([0.0, 0.0, 1.0, 0.0])
    v = np.cross(x, b3)
    qq = np.array([v[0], v[1], v[2], 1.0 + c])
    return qq / np.linalg.norm(qq)


def _static_entities(m, sidecar, ts, pose, color) -> list:
    wps = (sidecar.get("waypoints") or []) if isinstance(sidecar, dict) else []
    obstacles = (sidecar.get("obstacles") or []) if isinstance(sidecar, dict) else []
    entities = []
    pts = [w["position"] for w in wps if isinstance(w, dict) and "position" in w]
    if pts:
        entities.append(m.SceneEntity(
            timestamp=ts, frame_id=WORLD, id="waypoints",
            spheres=[m.SpherePrimitive(pose=pose(p), size=m.Vector3(x=0.06, y=0.06, z=0.06),
                                       color=color(0.1, 0.7, 0.2, 0.9)) for p in pts],
            texts=[m.TextPrimitive(pose=pose(np.asarray(p, float) + [0.0, 0.0, 0.1]),
                                   billboard=True, font_size=14.0, scale_invariant=True,
                                   color=color(0.1, 0.5, 0.1), text=f"waypoint {k}")
                   for k, p in enumerate(pts)]))
    spheres = [m.SpherePrimitive(pose=pose(o["center"]),
                                 size=m.Vector3(x=2 * o["radius"], y=2 * o["radius"],
                                                z=2 * o["radius"]),
                                 color=color(0.5, 0.5, 0.5, 0.5))
               for o in obstacles if isinstance(o, dict) and "center" in o and "radius" in o]
    if spheres:
        entities.append(m.SceneEntity(timestamp=ts, frame_id=WORLD, id="obstacles",
                                      spheres=spheres))
    return entities
