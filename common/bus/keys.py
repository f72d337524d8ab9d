"""Key expressions of a run (contract; documented in docs/contract.md). MCAP topics are these."""

from __future__ import annotations

import re

from common.control.registry import NAMES as CONTROLLERS

PREFIX = "dmpc"

ROLES = ("plant", "recorder", "estimator", "planner", "viewer") + CONTROLLERS
#: the supervisors' roles on the bus (launch.py, a joined host's), beside the processes'
SUPERVISORS = ("launch", "supervisor")
_ROBOT_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_robot(robot: str) -> str:
    """A robot name is 1-64 of [A-Za-z0-9_-] (it becomes one chunk of every key)."""
    if not _ROBOT_RE.match(robot or ""):
        raise ValueError(f"invalid robot name {robot!r}: use 1-64 letters, digits, '_' or '-'")
    return robot


class Keys:
    """All key expressions of robot ``robot``, from one place."""

    def __init__(self, robot: str = "rov0"):
        self.robot = check_robot(robot)
        self.root = f"{PREFIX}/{robot}"
        self.all = f"{self.root}/**"
        #: estimator (or, with ideal sensors and none, plant) -> all, every step
        self.state = f"{self.root}/state"
        #: plant -> estimator, every step: the readings of the sensors that sampled and the
        #: force commanded over the step before
        self.measurement = f"{self.root}/measurement"
        #: plant -> the recorder: the simulator's ground truth, every step (no controller
        #: reads it; the summaries' tracking errors are computed from it)
        self.truth = f"{self.root}/truth"
        self.reference = f"{self.root}/reference"  #: plant -> controllers, target over the horizon
        #: planner -> all, with each window: the user's path and the target over it
        self.path = f"{self.root}/path"
        #: planner -> plant: the target, a window of it ahead of the plant at a time
        self.target = f"{self.root}/target"
        #: planner -> plant, lockstep, every step: its verdict on the step's state (the
        #: target stays, or a window from the next step is being planned)
        self.target_check = f"{self.root}/target_check"
        #: anyone (``launch.py goto``) -> planner: a new path for the rest of the run
        self.path_request = f"{self.root}/path/request"
        self.thrust = f"{self.root}/thrust"  #: plant -> all, applied thrust every step
        #: every process's events (``event/<role>``): lifecycle, warnings, errors
        self.event_any = f"{self.root}/event/*"
        #: the controllers' final plans of each step (to the plant), and every exchange
        #: round's plans (to their peers)
        self.plan_any = f"{self.root}/plan/*"
        self.round_any = f"{self.root}/round/*"
        self.alive_any = f"{self.root}/alive/*"
        #: launch.py -> the hosts that join the run: its settings, every second
        self.run = f"{self.root}/run"
        #: every process -> anyone watching, once a second while its main loop runs
        self.heartbeat_any = f"{self.root}/heartbeat/*"

        self.foxglove = FoxgloveTopics(self.root)  #: topics the recorder derives for Foxglove

    def plan(self, controller: str) -> str:
        """A controller's final plan of each step."""
        return f"{self.root}/plan/{controller}"

    def round(self, controller: str) -> str:
        """A controller's plan of each exchange round (the peers plan on them)."""
        return f"{self.root}/round/{controller}"

    def alive(self, role: str) -> str:
        """Liveliness token of a process (declared once it is ready)."""
        return f"{self.root}/alive/{role}"

    def event(self, role: str) -> str:
        """The events of a process: each role publishes on its own key (so access rules
        can tell who sent one, and a receiver checks the ``source`` against it)."""
        return f"{self.root}/event/{role}"

    def heartbeat(self, role: str) -> str:
        """A process's heartbeat (``common.process.heartbeat``)."""
        return f"{self.root}/heartbeat/{role}"

    def role_of_alive(self, key: str) -> str:
        return parse_key(key)[1] or ""

    def parse(self, key) -> tuple[str | None, str | None]:
        """(kind, name) of a key of this run: ("plan", "heave") for plan/heave, ("state",
        None) for state; (None, None) for a key that is not one of the run's."""
        return parse_key(key, self.root)


class FoxgloveTopics:
    """The Foxglove topics of robot ``robot``, under ``dmpc/<robot>/foxglove/``."""

    def __init__(self, root: str):
        """``root`` is the run's key prefix, ``Keys(robot).root`` (``dmpc/<robot>``)."""
        base = f"{root}/foxglove"
        self.tf = (
            f"{base}/tf"  #: foxglove.FrameTransform: world->ned (static), ned-><robot>/base_link
        )
        self.pose = f"{base}/pose"  #: foxglove.PoseInFrame: robot pose in ned, every state
        self.path = (
            f"{base}/path"  #: foxglove.PosesInFrame: travelled path, every PATH_EVERY states
        )
        self.reference_path = (
            f"{base}/reference_path"  #: foxglove.PosesInFrame: user's reference, once
        )
        self.target_path = (
            f"{base}/target_path"  #: foxglove.PosesInFrame: controllers' target, once
        )
        self.scene = f"{base}/scene"  #: foxglove.SceneUpdate: body box on <robot>/base_link
        self.log = f"{base}/log"  #: foxglove.Log: every event, for the Log panel
        self.thrusters = f"{base}/thrusters"  #: foxglove.SceneUpdate: an arrow per thrust
        self.horizons = f"{base}/horizons"  #: foxglove.SceneUpdate: each final plan's x_pred
        self.metrics = f"{base}/metrics"  #: dmpc.metrics: each step's errors, thrusts, timing


def parse_key(key, root: str | None = None) -> tuple[str | None, str | None]:
    """The one topic parser: (kind, name) of ``dmpc/<robot>/<kind>[/<name>]`` (under
    ``root`` if given); (None, None) for anything else."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != PREFIX:
        return None, None
    if root is not None and "/".join(parts[:2]) != root:
        return None, None
    return parts[2], ("/".join(parts[3:]) if len(parts) > 3 else None)


def kind_of(key) -> str | None:
    """The kind of a run's key (``state``, ``plan``, ``event``, ...), None for another key."""
    return parse_key(key)[0]
