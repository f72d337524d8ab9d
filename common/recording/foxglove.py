"""Foxglove well-known messages derived from the run's ``state``, ``path`` and ``event``
messages.

Pure functions from our messages to JSON messages that validate against Foxglove's official
JSON Schemas (npm ``@foxglove/schemas``, vendored in ``common/foxglove_schemas/``), plus
``FoxgloveDeriver``, which the recorder feeds with every valid state and path.

Frames (all right-handed, metres):

- ``world``: Foxglove's 3D-panel frame, z up.
- ``ned``: the run's inertial frame, x north, y east, z down. ``world -> ned`` is a static
  rotation of pi about x (quaternion x=1, y=0, z=0, w=0): north is world +x, east world -y,
  down world -z, so depth is shown below the surface.
- ``<robot>/base_link``: the robot's body frame (x forward, y starboard, z down), placed in ``ned``
  by ``eta`` = [x, y, z, phi, theta, psi] (m, rad; ZYX Euler angles, Fossen's Rzyx).

Timestamps are ``{sec, nsec}`` of simulated time (``sim_ns``: a state's ``t``, from 0 at
the run's first step), as the recording's ``log_time`` is: Foxglove's 3D panel positions a
message by this field, and its timeline by ``log_time``.
"""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path

from common.bus.keys import FoxgloveTopics  # noqa: F401  (defined with every other key expression)
from common.model.params import ThrusterGeometry
from common.tracking import JOIN_BOUND_M

SCHEMA_DIR = Path(__file__).with_name("foxglove_schemas")
FRAME_TRANSFORM = "foxglove.FrameTransform"
POSE_IN_FRAME = "foxglove.PoseInFrame"
POSES_IN_FRAME = "foxglove.PosesInFrame"
SCENE_UPDATE = "foxglove.SceneUpdate"
LOG = "foxglove.Log"
SCHEMA_NAMES = (FRAME_TRANSFORM, POSE_IN_FRAME, POSES_IN_FRAME, SCENE_UPDATE, LOG)
#: an event's level -> foxglove.LogLevel (INFO 2, WARNING 3, ERROR 4; UNKNOWN 0)
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4}

WORLD, NED, BASE_LINK = "world", "ned", "base_link"
#: world -> ned: rotation of pi about x (NED's z down in Foxglove's z-up world).
NED_IN_WORLD = {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}
IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}

BODY_SIZE = (0.30, 0.20, 0.12)  #: displayed body box, m, along base_link x, y, z
BODY_COLOR = {"r": 1.0, "g": 0.55, "b": 0.0, "a": 0.9}

PATH_EVERY = 10  #: the travelled path is re-sent every this many states
PATH_MAX_POSES = 1000  #: ... with at most this many poses (decimated beyond)


@cache
def load_schema(name: str) -> dict:
    """The official JSON Schema of ``foxglove.<Name>`` (vendored copy, @foxglove/schemas).

    Raises ``KeyError`` for a schema that is not vendored."""
    path = SCHEMA_DIR / f"{name}.json"
    if name not in SCHEMA_NAMES or not path.is_file():
        raise KeyError(name)
    return json.loads(path.read_text())


# -- building blocks ----------------------------------------------------------------------
def sim_ns(t: float) -> int:
    """Simulated time ``t`` (s, >= 0) as ns: the recording's ``log_time`` and the Foxglove
    messages' timestamps."""
    return max(0, round(float(t) * 1e9))


def stamp_of(msg: dict) -> int:
    """The simulated time (ns) a derived message is stamped with: its ``timestamp``, or a
    scene update's first entity's (0 for one with neither): where it is logged."""
    stamp = msg.get("timestamp")
    if stamp is None and msg.get("entities"):
        stamp = msg["entities"][0].get("timestamp")
    return 0 if stamp is None else stamp["sec"] * 1_000_000_000 + stamp["nsec"]


def timestamp(stamp_ns: int) -> dict:
    """Foxglove time ``{sec, nsec}`` of ``stamp_ns`` (ns since the Unix epoch, >= 0)."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def quaternion_from_euler(phi: float, theta: float, psi: float) -> dict:
    """Unit quaternion {x, y, z, w} of the ZYX Euler angles (rad): roll ``phi`` about x,
    pitch ``theta`` about y, yaw ``psi`` about z, composed Rz(psi) Ry(theta) Rx(phi) — the
    body-to-NED rotation Rzyx of Fossen (``common.model.dynamics.rotation_J1``)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return {
        "x": sr * cp * cy - cr * sp * sy,
        "y": cr * sp * cy + sr * cp * sy,
        "z": cr * cp * sy - sr * sp * cy,
        "w": cr * cp * cy + sr * sp * sy,
    }


def vector3(p) -> dict:
    """{x, y, z} of a 3-sequence (m)."""
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def pose_of_eta(eta) -> dict:
    """foxglove.Pose of ``base_link`` in ``ned`` from eta [x, y, z, phi, theta, psi] (m, rad)."""
    return {"position": vector3(eta[:3]), "orientation": quaternion_from_euler(*eta[3:6])}


# -- messages -----------------------------------------------------------------------------
def ned_in_world_transform(stamp_ns: int) -> dict:
    """foxglove.FrameTransform world -> ned (static: z down shown in Foxglove's z-up world)."""
    return {
        "timestamp": timestamp(stamp_ns),
        "parent_frame_id": WORLD,
        "child_frame_id": NED,
        "translation": vector3((0.0, 0.0, 0.0)),
        "rotation": dict(NED_IN_WORLD),
    }


def body_frame(robot: str) -> str:
    """The body frame of ``robot``: ``<robot>/base_link``, so that two robots' recordings
    overlay in one 3D panel (they share ``world`` and ``ned``)."""
    return f"{robot}/{BASE_LINK}"


def base_link_transform(state: dict, frame: str = BASE_LINK) -> dict:
    """foxglove.FrameTransform ned -> the body ``frame`` from a state message (``eta``,
    ``t``)."""
    pose = pose_of_eta(state["eta"])
    return {
        "timestamp": timestamp(sim_ns(state["t"])),
        "parent_frame_id": NED,
        "child_frame_id": frame,
        "translation": pose["position"],
        "rotation": pose["orientation"],
    }


def pose_in_frame(state: dict) -> dict:
    """foxglove.PoseInFrame: the robot's pose in ``ned`` from a state message."""
    return {
        "timestamp": timestamp(sim_ns(state["t"])),
        "frame_id": NED,
        "pose": pose_of_eta(state["eta"]),
    }


def log_message(event: dict, stamp_ns: int) -> dict:
    """foxglove.Log of an event message: its level, ``kind: text``, its source as name."""
    return {
        "timestamp": timestamp(stamp_ns),
        "level": LOG_LEVELS.get(event.get("level"), 0),
        "message": f"{event['kind']}: {event['text']}",
        "name": str(event.get("source", "")),
        "file": "",
        "line": 0,
    }


def poses_in_frame(stamp_ns: int, poses, frame_id: str = NED) -> dict:
    """foxglove.PosesInFrame of a list of foxglove.Pose dicts in ``frame_id``."""
    return {"timestamp": timestamp(stamp_ns), "frame_id": frame_id, "poses": list(poses)}


def points_path(stamp_ns: int, points) -> dict:
    """foxglove.PosesInFrame in ``ned`` of positions [[x, y, z], ...] (m), identity
    orientations (a path: Foxglove draws it as a line or as arrows)."""
    return poses_in_frame(
        stamp_ns, ({"position": vector3(p), "orientation": dict(IDENTITY)} for p in points)
    )


def body_scene(stamp_ns: int, frame: str = BASE_LINK) -> dict:
    """foxglove.SceneUpdate with one entity: a box of ``BODY_SIZE`` (m) centred on
    ``base_link`` and locked to it, so the 3D panel shows the robot's body."""
    cube = {
        "pose": {"position": vector3((0.0, 0.0, 0.0)), "orientation": dict(IDENTITY)},
        "size": vector3(BODY_SIZE),
        "color": dict(BODY_COLOR),
    }
    entity = {
        "timestamp": timestamp(stamp_ns),
        "frame_id": frame,
        "id": "body",
        "lifetime": {"sec": 0, "nsec": 0},  # zero: until replaced
        "frame_locked": True,
        "metadata": [],
        "arrows": [],
        "cubes": [cube],
        "spheres": [],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }
    return {"deletions": [], "entities": [entity]}


def _entity(stamp_ns: int, frame: str, entity_id: str, **primitives) -> dict:
    """A foxglove.SceneEntity locked to ``frame``, until replaced, with ``primitives``."""
    entity = {
        "timestamp": timestamp(stamp_ns),
        "frame_id": frame,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        entity[kind] = primitives.get(kind, [])
    entity["models"] = []
    return entity


def _quaternion_from_x(d) -> dict:
    """The rotation that takes +x to the unit vector ``d`` (an arrow's orientation)."""
    x, y, z = (float(v) for v in d)
    w = 1.0 + x
    if w < 1e-9:  # d = -x: half a turn about z
        return {"x": 0.0, "y": 0.0, "z": 1.0, "w": 0.0}
    n = math.sqrt(w * w + z * z + y * y)
    return {"x": 0.0, "y": -z / n, "z": y / n, "w": w / n}


#: the longest thruster arrow (at the thruster's limit), m
ARROW_MAX_M = 0.15
THRUSTER_COLOR = {"r": 0.2, "g": 0.7, "b": 1.0, "a": 1.0}
SATURATED_COLOR = {"r": 1.0, "g": 0.25, "b": 0.2, "a": 1.0}


def thruster_scene(stamp_ns: int, thrusts, geometry, frame: str = BASE_LINK) -> dict:
    """foxglove.SceneUpdate on the body ``frame``: each thruster an arrow from its place,
    along its thrust (reversed when the thrust is negative), its length ``ARROW_MAX_M`` at
    the thruster's limit, red when at the limit. ``geometry``: a ThrusterGeometry."""
    arrows = []
    for r, d, f, fmax in zip(
        geometry.positions(), geometry.directions(), thrusts, geometry.thrust_max, strict=True
    ):
        frac = max(-1.0, min(1.0, float(f) / float(fmax)))
        way = [(1.0 if frac >= 0 else -1.0) * float(v) for v in d]
        length = max(abs(frac) * ARROW_MAX_M, 1e-3)
        arrows.append(
            {
                "pose": {"position": vector3(r), "orientation": _quaternion_from_x(way)},
                "shaft_length": length,
                "shaft_diameter": 0.01,
                "head_length": 0.02,
                "head_diameter": 0.025,
                "color": dict(SATURATED_COLOR if abs(frac) >= 0.999 else THRUSTER_COLOR),
            }
        )
    return {"deletions": [], "entities": [_entity(stamp_ns, frame, "thrusters", arrows=arrows)]}


#: one colour per controller's predicted horizon, in registry order (cycled)
HORIZON_COLORS = (
    {"r": 1.0, "g": 0.6, "b": 0.1, "a": 1.0},
    {"r": 0.3, "g": 0.9, "b": 0.3, "a": 1.0},
    {"r": 0.9, "g": 0.3, "b": 0.9, "a": 1.0},
    {"r": 0.2, "g": 0.8, "b": 0.9, "a": 1.0},
    {"r": 1.0, "g": 1.0, "b": 0.3, "a": 1.0},
)


def horizon_scene(stamp_ns: int, controller: str, x_pred, color: dict) -> dict:
    """foxglove.SceneUpdate in ``ned``: a controller's predicted positions over its horizon
    (a plan's ``x_pred``) as a line, entity ``horizon/<controller>`` (replaced by its next)."""
    line = {
        "type": 0,  # LINE_STRIP
        "pose": {"position": vector3((0.0, 0.0, 0.0)), "orientation": dict(IDENTITY)},
        "thickness": 3.0,
        "scale_invariant": True,
        "points": [vector3(row[:3]) for row in x_pred],
        "color": dict(color),
        "colors": [],
        "indices": [],
    }
    entity = _entity(stamp_ns, NED, f"horizon/{controller}", lines=[line])
    return {"deletions": [], "entities": [entity]}


class TravelledPath:
    """The poses the robot went through, kept to at most ``max_poses`` by decimation.

    Every ``stride``-th state is kept (``stride`` starts at 1); when the list would exceed
    ``max_poses``, every other kept pose is dropped and ``stride`` doubles, so the poses stay
    evenly spaced in steps and the re-sent message stays bounded. The newest state is always
    the last pose of ``message()``.
    """

    def __init__(self, max_poses: int = PATH_MAX_POSES):
        if max_poses < 2:
            raise ValueError("max_poses must be at least 2")
        self.max_poses = max_poses
        self.stride = 1
        self._kept: list[dict] = []
        self._latest: dict | None = None
        self._count = 0
        self._stamp_ns = 0

    def __len__(self) -> int:
        return self._count

    def add(self, state: dict) -> None:
        """Record the pose of a state message (``eta``, ``t``)."""
        pose = _rounded_pose(pose_of_eta(state["eta"]))
        self._stamp_ns = sim_ns(state["t"])
        if self._count % self.stride == 0:
            self._kept.append(pose)
            self._latest = None
            if len(self._kept) >= self.max_poses:  # room for the newest pose
                self._kept = self._kept[::2]
                self.stride *= 2
        else:
            self._latest = pose
        self._count += 1

    def message(self) -> dict:
        """foxglove.PosesInFrame in ``ned`` of the kept poses and the newest one, stamped
        with the newest state's time."""
        poses = self._kept + ([self._latest] if self._latest is not None else [])
        return poses_in_frame(self._stamp_ns, poses)


def _rounded_pose(pose: dict) -> dict:
    """The pose rounded to 0.1 mm and 1e-6 (a path is for display: smaller file)."""
    return {
        "position": {k: round(v, 4) for k, v in pose["position"].items()},
        "orientation": {k: round(v, 6) for k, v in pose["orientation"].items()},
    }


#: the per-step figures for Foxglove's Plot panel (our own schema: no well-known one fits)
METRICS = "dmpc.metrics"


@cache
def metrics_schema() -> dict:
    """The JSON Schema of ``dmpc.metrics``: one message per applied step."""
    num = {"type": "number"}
    five = {"type": "array", "items": num, "minItems": 5, "maxItems": 5}
    return {
        "title": METRICS,
        "description": "One applied step: tracking errors, thrusts against their limits, "
        "solve times, step latency and deadline misses (a key is left out when the run has "
        "no figure for it, e.g. no target on a baseline run)",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                "required": ["sec", "nsec"],
            },
            "seq": {"type": "integer", "description": "the step k"},
            "t": {**num, "description": "simulated time of the step, s"},
            "error_path_cm": {**num, "description": "|true position - the path's|, cm"},
            "error_path_rms_cm": {**num, "description": "RMS of error_path_cm, the run so far"},
            "error_path_max_cm": {**num, "description": "max of error_path_cm, the run so far"},
            "joined_s": {
                **num,
                "description": "since when error_path_cm has stayed within join_bound_cm, s "
                "(left out while it is beyond): the robot's join time if it stays",
            },
            "join_bound_cm": {**num, "description": "the bound of joined_s, cm"},
            "joined_rms_cm": {**num, "description": "RMS of error_path_cm since joined_s"},
            "error_target_cm": {
                **num,
                "description": "|true position - the controllers' target's|, cm",
            },
            "thrust": {**five, "description": "applied thrusts T1..T5, N"},
            "thrust_limit": {**five, "description": "the thrusters' limits, N"},
            "thrust_fraction": {**five, "description": "thrust / limit, -1..1"},
            "saturated": {"type": "boolean", "description": "a thruster at its limit"},
            "step_latency_ms": {
                **num,
                "description": "the state's stamp to the last final plan in, ms",
            },
            "deadline_misses": {"type": "integer", "description": "plans late this step"},
            "deadline_misses_total": {"type": "integer", "description": "since the start"},
            "safe_hold": {"type": "integer", "description": "inputs from the safe hold"},
            "solve_ms": {
                "type": "object",
                "additionalProperties": num,
                "description": "each controller's final-round solve time, ms",
            },
        },
        "required": ["timestamp", "seq", "t", "thrust", "thrust_limit", "thrust_fraction"],
    }


class StepMetrics:
    """``dmpc.metrics`` of each applied step, from the step's ``truth``, ``reference``,
    final plans and ``thrust`` (which ends the step: the others come before it)."""

    KEEP = 50  #: steps of truths, targets and solve times kept waiting for their thrust

    def __init__(self, thrust_max):
        self.limits = [float(v) for v in thrust_max]
        self.truth: dict = {}  #: seq -> (position, path position)
        self.target: dict = {}  #: seq -> the target's position
        self.solve: dict = {}  #: seq -> {controller: ms}
        self.misses = 0
        #: the path error so far: squares' sum, count, max; since the join: start, sum, count
        self._whole = [0.0, 0, 0.0]
        self._joined: list | None = None

    def _track(self, t: float, err_cm: float) -> dict:
        """The run-so-far figures of the path error (whole run, and since it joined)."""
        w = self._whole
        w[0] += err_cm**2
        w[1] += 1
        w[2] = max(w[2], err_cm)
        out = {"error_path_rms_cm": math.sqrt(w[0] / w[1]), "error_path_max_cm": w[2]}
        bound = 100 * JOIN_BOUND_M
        out["join_bound_cm"] = bound
        if not err_cm <= bound:
            self._joined = None
            return out
        if self._joined is None:
            self._joined = [t, 0.0, 0]
        j = self._joined
        j[1] += err_cm**2
        j[2] += 1
        out["joined_s"] = j[0]
        out["joined_rms_cm"] = math.sqrt(j[1] / j[2])
        return out

    def _keep(self, book: dict, seq: int, value) -> None:
        if seq not in book:
            book[seq] = value
            for old in [s for s in book if s < seq - self.KEEP]:
                del book[old]

    def on_truth(self, truth: dict) -> None:
        self._keep(self.truth, truth["seq"], (truth["eta"][:3], truth["eta_ref"][:3]))

    def on_reference(self, ref: dict) -> None:
        if ref.get("x_ref"):
            self._keep(self.target, ref["seq"], ref["x_ref"][0][:3])

    def on_plan(self, plan: dict) -> None:
        if plan.get("final"):
            self.solve.setdefault(plan["seq"], {})
            self.solve[plan["seq"]].setdefault(plan["controller"], float(plan["solve_ms"]))
            self._keep(self.solve, plan["seq"], None)

    def on_thrust(self, thrust: dict) -> dict:
        """The step's metrics message."""
        k = thrust["seq"]
        misses = len(thrust.get("deadline_miss") or {})
        self.misses += misses
        thrusts = [float(f) for f in thrust["thrusts"]]
        msg = {
            "timestamp": timestamp(sim_ns(thrust["t"])),
            "seq": k,
            "t": float(thrust["t"]),
            "thrust": thrusts,
            "thrust_limit": list(self.limits),
            "thrust_fraction": [f / m for f, m in zip(thrusts, self.limits, strict=True)],
            "saturated": bool(thrust["saturated"]),
            "step_latency_ms": (thrust["plans_in_ns"] - thrust["state_stamp_ns"]) / 1e6,
            "deadline_misses": misses,
            "deadline_misses_total": self.misses,
            "safe_hold": len(thrust.get("fallback") or {}),
            "solve_ms": dict(sorted((self.solve.get(k) or {}).items())),
        }
        if k in self.truth:
            position, on_path = self.truth[k]
            msg["error_path_cm"] = 100 * math.dist(position, on_path)
            msg.update(self._track(msg["t"], msg["error_path_cm"]))
            if k in self.target:
                msg["error_target_cm"] = 100 * math.dist(position, self.target[k])
        return msg


class FoxgloveDeriver:
    """Turns the run's messages into Foxglove messages.

    Each ``on_*`` method returns a list of ``(topic, schema_name, message)``, stamped with
    simulated time (a path: the newest state's); the recorder writes them at that time and
    the live view serves them. ``derive`` picks the method for a message's type.
    """

    def __init__(
        self,
        root: str,
        path_every: int = PATH_EVERY,
        max_poses: int = PATH_MAX_POSES,
        geometry=None,
    ):
        """``root``: the run's key prefix (``Keys(robot).root``); ``geometry``: the
        thrusters' (``ThrusterGeometry``, the model's by default)."""
        self.topics = FoxgloveTopics(root)
        self.body = body_frame(root.split("/")[1])
        self.path_every = path_every
        self.travelled = TravelledPath(max_poses)
        self._static_sent = False
        self.now_ns = 0  #: the newest state's simulated time, ns
        self.geometry = geometry if geometry is not None else ThrusterGeometry()
        self.colors: dict = {}  #: controller -> its horizon's colour
        self.metrics = StepMetrics(self.geometry.thrust_max)

    def schemas(self) -> dict:
        """Topic -> schema name of every topic it derives."""
        t = self.topics
        return {
            t.tf: FRAME_TRANSFORM,
            t.pose: POSE_IN_FRAME,
            **{topic: POSES_IN_FRAME for topic in (t.path, t.reference_path, t.target_path)},
            **{topic: SCENE_UPDATE for topic in (t.scene, t.thrusters, t.horizons)},
            t.log: LOG,
            t.metrics: METRICS,
        }

    def derive(self, type_name: str, msg: dict) -> list:
        """The Foxglove messages that follow from a valid message of type ``type_name``."""
        on = {
            "state": self.on_state,
            "path": self.on_path,
            "thrust": self.on_thrust,
            "plan": self.on_plan,
            "event": self.on_event,
            "truth": self.on_truth,
            "reference": self.on_reference,
        }.get(type_name)
        return on(msg) if on is not None else []

    def on_truth(self, truth: dict) -> list:
        self.metrics.on_truth(truth)
        return []

    def on_reference(self, ref: dict) -> list:
        self.metrics.on_reference(ref)
        return []

    def _static(self, stamp_ns: int) -> list:
        """world -> ned and the body box, once, before anything that needs them."""
        if self._static_sent:
            return []
        self._static_sent = True
        t = self.topics
        return [
            (t.tf, FRAME_TRANSFORM, ned_in_world_transform(stamp_ns)),
            (t.scene, SCENE_UPDATE, body_scene(stamp_ns, self.body)),
        ]

    def on_path(self, path: dict) -> list:
        """The reference path and the controllers' target path (``points``,
        ``target_points``: [[x, y, z], ...] in NED, m) as foxglove.PosesInFrame."""
        t, stamp = self.topics, self.now_ns
        return self._static(stamp) + [
            (t.reference_path, POSES_IN_FRAME, points_path(stamp, path["points"])),
            (t.target_path, POSES_IN_FRAME, points_path(stamp, path["target_points"])),
        ]

    def on_state(self, state: dict) -> list:
        """ned -> base_link and the pose every state; the travelled path every
        ``path_every`` states (and on the first)."""
        t = self.topics
        self.now_ns = max(self.now_ns, sim_ns(state["t"]))
        out = self._static(self.now_ns)
        out.append((t.tf, FRAME_TRANSFORM, base_link_transform(state, self.body)))
        out.append((t.pose, POSE_IN_FRAME, pose_in_frame(state)))
        self.travelled.add(state)
        if (len(self.travelled) - 1) % self.path_every == 0:
            out.append((t.path, POSES_IN_FRAME, self.travelled.message()))
        return out

    def on_thrust(self, thrust: dict) -> list:
        """The thrusters' arrows of the step's applied thrusts."""
        msg = thruster_scene(self.now_ns, thrust["thrusts"], self.geometry, self.body)
        metrics = self.metrics.on_thrust(thrust)
        return [(self.topics.thrusters, SCENE_UPDATE, msg), (self.topics.metrics, METRICS, metrics)]

    def on_plan(self, plan: dict) -> list:
        """A final plan's predicted horizon as a line (the others are rounds of a step)."""
        if not plan.get("final"):
            return []
        self.metrics.on_plan(plan)
        name = plan["controller"]
        color = self.colors.setdefault(name, HORIZON_COLORS[len(self.colors) % len(HORIZON_COLORS)])
        msg = horizon_scene(self.now_ns, name, plan["x_pred"], color)
        return [(self.topics.horizons, SCENE_UPDATE, msg)]

    def on_event(self, event: dict) -> list:
        """The event as foxglove.Log, at the newest state's time."""
        return [(self.topics.log, LOG, log_message(event, self.now_ns))]

    def on_finish(self) -> list:
        """The travelled path up to the last state (if not just sent)."""
        n = len(self.travelled)
        if n == 0 or (n - 1) % self.path_every == 0:
            return []
        return [(self.topics.path, POSES_IN_FRAME, self.travelled.message())]
