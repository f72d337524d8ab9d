"""The controllers of this project, each declared once.

A *controller* is one process that publishes plans on ``plan/<name>``; a *scheme* (what
``launch.py --controller`` chooses) is the set of controllers that together decide the
five actuated inputs [X, Z, K, M, N]. The distributed MPC is one scheme of five
single-input controllers exchanging plans; each baseline is a scheme of one controller.

Everything that depends on which controllers exist reads this table: the key expressions
(``common.bus.keys``), the plan message's checks (``common.bus.messages``), the plant's
plan book and coverage, the agents' process, launch.py and the report. Adding a
controller is one module with its factory plus one line in ``CONTROLLERS``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

#: a plan's ``u`` over the horizon: N samples (N numbers for one input, N rows otherwise)
HORIZON = "horizon"
#: a plan's ``u`` is one sample of its inputs (a control law, no prediction)
SAMPLE = "sample"
ALL_INPUTS = (0, 1, 2, 3, 4)


@dataclass(frozen=True)
class Controller:
    """One controller: its name (role, key chunk), the scheme it belongs to, the actuated
    inputs it decides, the shape of its plans, and where its core is built."""

    name: str
    scheme: str
    inputs: tuple  #: indices into [X, Z, K, M, N] it decides
    plan: str  #: HORIZON or SAMPLE
    #: "module:callable"; called as factory(name, params, settings), it returns the core,
    #: whose ``plan(seq, x0, window)`` (or, if ``exchanges``, ``plan(seq, round, x0,
    #: window, peer_plans)``) gives an ``agents.core.Plan``
    factory: str
    doc: str
    velocity: int | None = None  #: the body velocity (index into nu) it owns, if any
    exchanges: bool = False  #: exchanges plans with its scheme's peers every round
    #: the peers whose inputs it optimises with its own (its neighbourhood, nearest first;
    #: it applies only its own): the inputs that act with its own against what neither
    #: can meet alone
    partners: tuple = ()

    def plan_shape(self, horizon: int) -> tuple:
        """The shape of a plan's ``u`` in a run of horizon N."""
        if self.plan == SAMPLE:
            return (len(self.inputs),)
        return (horizon,) if len(self.inputs) == 1 else (horizon, len(self.inputs))

    def samples(self, u) -> list:
        """A plan's ``u`` as samples over its horizon (one sample for a control law)."""
        return [u] if self.plan == SAMPLE else u

    def build(self, params, settings):
        """The controller's core (imported only when a process builds it)."""
        module, _, attr = self.factory.partition(":")
        return getattr(importlib.import_module(module), attr)(self.name, params, settings)


_SUB = "agents.core:subsystem_agent"
#: The subsystems' neighbourhoods follow the robot's geometry. Nothing pushes sideways: a
#: sway force is met by turning into it and pushing with surge (yaw and surge), or by
#: rolling and pushing with heave (roll and heave); depth at a pitch angle is heave's and
#: pitch's together. Each lists all four peers, nearest first: ``--neighbours`` takes the
#: first 0-4 of them (4: every agent optimises all five inputs and applies its own).
CONTROLLERS = (
    Controller(
        "surge",
        "dmpc",
        (0,),
        HORIZON,
        _SUB,
        "surge force X, velocity u",
        0,
        True,
        ("yaw", "pitch", "heave", "roll"),
    ),
    Controller(
        "heave",
        "dmpc",
        (1,),
        HORIZON,
        _SUB,
        "heave force Z, velocity w",
        2,
        True,
        ("roll", "pitch", "surge", "yaw"),
    ),
    Controller(
        "roll",
        "dmpc",
        (2,),
        HORIZON,
        _SUB,
        "roll moment K, rate p",
        3,
        True,
        ("heave", "yaw", "pitch", "surge"),
    ),
    Controller(
        "pitch",
        "dmpc",
        (3,),
        HORIZON,
        _SUB,
        "pitch moment M, rate q",
        4,
        True,
        ("heave", "surge", "roll", "yaw"),
    ),
    Controller(
        "yaw",
        "dmpc",
        (4,),
        HORIZON,
        _SUB,
        "yaw moment N, rate r",
        5,
        True,
        ("surge", "roll", "pitch", "heave"),
    ),
    Controller(
        "cmpc", "cmpc", ALL_INPUTS, HORIZON, "agents.core:centralised_mpc", "centralised NMPC"
    ),
    Controller(
        "bsc", "bsc", ALL_INPUTS, SAMPLE, "agents.backstepping:backstepping", "backstepping"
    ),
    Controller("pd", "pd", ALL_INPUTS, SAMPLE, "agents.pd:pd_controller", "PD on the target"),
)
BY_NAME = {c.name: c for c in CONTROLLERS}
NAMES = tuple(BY_NAME)
#: scheme -> its controllers, in the order of the inputs they decide
SCHEMES = {
    s: tuple(sorted((c for c in CONTROLLERS if c.scheme == s), key=lambda c: c.inputs))
    for s in dict.fromkeys(c.scheme for c in CONTROLLERS)
}
#: the scheme of single-input controllers that exchange plans: the distributed MPC
DISTRIBUTED = next(s for s, cs in SCHEMES.items() if all(c.exchanges for c in cs))
#: the distributed MPC's subsystems, in the order of their inputs
SUBSYSTEMS = SCHEMES[DISTRIBUTED]
SUBSYSTEM_NAMES = tuple(c.name for c in SUBSYSTEMS)


def controller(name: str) -> Controller:
    """The controller called ``name``; ValueError (one line) if there is none."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r}; expected one of {', '.join(NAMES)}"
        ) from None


def scheme(name: str) -> tuple:
    """The controllers of scheme ``name`` (``launch.py --controller``)."""
    try:
        return SCHEMES[name]
    except KeyError:
        raise ValueError(f"unknown scheme {name!r}; expected one of {', '.join(SCHEMES)}") from None


def peers_of(name: str) -> tuple:
    """The names of the controllers whose plans ``name`` waits for (its scheme's others,
    if it exchanges plans)."""
    c = controller(name)
    if not c.exchanges:
        return ()
    return tuple(p.name for p in SCHEMES[c.scheme] if p.name != name)


def inputs_of(names) -> dict:
    """controller -> the indices of [X, Z, K, M, N] it decides, for ``names``."""
    return {n: list(controller(n).inputs) for n in names}
