"""Who may publish and read what: the router's access rules of a secure run.

Deny by default. Each role (matched by its certificate's common name,
``common.security.certs.common_name``) may publish only its own keys of its own robot and
declare subscribers only on what it reads; the router delivers a publication to a
subscriber only if that subscriber's role reads the key. Every role publishes its own
``event/<role>`` and ``heartbeat/<role>`` and declares its own ``alive/<role>`` token, and
learns of the others' tokens. The table is the process graph's: a test checks that every
process of a run subscribes within it (each ``ready`` event lists what it reads).

The router is launch.py's own session: the rules apply to what comes in from, and goes
out to, the processes that connect to it, not to its own session.
"""

from __future__ import annotations

from common.bus.keys import PREFIX, ROLES, check_robot
from common.control.registry import NAMES as CONTROLLERS
from common.security.certs import DEFAULT_ROBOT, common_name

#: keys a role publishes, beside its own event/<role> and heartbeat/<role>
PUBLISHES: dict[str, tuple[str, ...]] = {
    "plant": ("state", "measurement", "truth", "reference", "thrust"),
    "estimator": ("state",),
    "planner": ("target", "target_check", "path"),
    "recorder": (),
    "viewer": (),  # the live view: it serves Foxglove, it publishes nothing on the bus
    "launch": ("run",),  # launch.py on a fleet's router: the run's settings, its events
    "supervisor": (),  # a joining host's supervisor: its own events
    "operator": ("path/request",),  # launch.py goto
    **{c: (f"plan/{c}", f"round/{c}") for c in CONTROLLERS},
}
#: what the live view reads: every key but the exchange rounds' plans
VIEWED = (
    "state", "truth", "measurement", "reference", "thrust", "path", "path/request",
    "target", "run", "plan/*", "event/*", "heartbeat/*",
)  # fmt: skip
#: keys a role reads (declares subscribers on, and is delivered)
SUBSCRIBES: dict[str, tuple[str, ...]] = {
    "plant": ("plan/*", "target", "target_check", "event/*"),
    "estimator": ("measurement", "event/*"),
    "planner": ("state", "path/request", "event/*", "reference"),
    "recorder": ("**",),
    "viewer": VIEWED,
    "launch": ("state", "event/*", "heartbeat/*"),
    "supervisor": ("state", "event/*", "heartbeat/*", "run"),
    "operator": ("event/*",),
    **{c: ("state", "reference", "round/*", "event/*") for c in CONTROLLERS},
}
#: roles with a process of their own that declares a liveliness token
TOKEN_ROLES = tuple(ROLES) + ("supervisor",)


def role_keys(role: str, robot: str) -> tuple[list[str], list[str]]:
    """(published, read) key expressions of ``role`` of ``robot``."""
    root = f"{PREFIX}/{check_robot(robot)}"
    pub = [f"{root}/{k}" for k in PUBLISHES[role]]
    pub += [f"{root}/event/{role}", f"{root}/heartbeat/{role}"]
    return pub, [f"{root}/{k}" for k in SUBSCRIBES[role]]


def access_control(robots=(DEFAULT_ROBOT,)) -> dict:
    """The Zenoh ``access_control`` configuration of a router serving ``robots``."""
    rules, subjects, policies = [], [], []

    def rule(rid: str, flows, messages, keys) -> str:
        rules.append(
            {
                "id": rid,
                "permission": "allow",
                "flows": list(flows),
                "messages": list(messages),
                "key_exprs": list(keys),
            }
        )
        return rid

    for robot in robots:
        root = f"{PREFIX}/{check_robot(robot)}"
        # every role of the robot: what others subscribe to (so that a publisher knows
        # where to send), and the others' liveliness tokens
        common = [
            rule(f"{robot}/declarations", ["egress"], ["declare_subscriber"], [f"{root}/**"]),
            rule(
                f"{robot}/liveliness",
                ["ingress", "egress"],
                ["declare_liveliness_subscriber", "liveliness_query", "reply"],
                [f"{root}/alive/*"],
            ),
            rule(f"{robot}/tokens-out", ["egress"], ["liveliness_token"], [f"{root}/alive/*"]),
        ]
        for role in PUBLISHES:
            pub, sub = role_keys(role, robot)
            own = [
                rule(f"{robot}/{role}/put", ["ingress"], ["put"], pub),
                rule(f"{robot}/{role}/subscribe", ["ingress"], ["declare_subscriber"], sub),
                rule(f"{robot}/{role}/deliver", ["egress"], ["put"], sub),
            ]
            if role in TOKEN_ROLES:
                own.append(
                    rule(
                        f"{robot}/{role}/token",
                        ["ingress"],
                        ["liveliness_token"],
                        [f"{root}/alive/{role}"],
                    )
                )
            sid = f"{robot}/{role}"
            subjects.append({"id": sid, "cert_common_names": [common_name(role, robot)]})
            policies.append({"id": sid, "rules": common + own, "subjects": [sid]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
