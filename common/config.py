"""The settings of a run, each declared once, with its default, unit and a one-line doc.

``RunConfig`` is the one place a setting lives. From it come launch.py's flags
(``add_arguments``), the flags launch.py gives each process it starts (``child_argv``: the
same flags, so each process parses them with the same parser), ``summary.json``'s
``config`` and the recording's ``dmpc.config`` metadata (``as_dict``). Settings of scope
``run`` reach every process; those of scope ``launch`` are launch.py's own. The Zenoh
flags (where a process listens and connects) are not run settings: each process has its
own (``common.bus.transport.add_zenoh_args``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from dataclasses import dataclass, field

from common.bus.faults import parse_faults
from common.bus.keys import check_robot
from common.control import registry
from common.control.settings import (
    WEIGHT_SETS,
    MPCSettings,
    default_attitude_smooth,
    default_mixing,
    default_rounds,
)
from common.model.disturbance import check_disturbance
from common.model.params import DT
from common.model.plant_params import load_plant_params
from common.model.sensors import check_sensors
from common.process.cli import (
    address,
    float_in,
    fraction,
    int_in,
    non_negative_float,
    positive_float,
)

RUN, LAUNCH = "run", "launch"


def setting(default, doc: str, unit: str = "", *, parse=None, choices=None, scope=RUN, **kw):
    """A field of ``RunConfig``: its default, what it means, its unit, how its flag is read
    (``parse`` a text -> value function, or ``choices``) and who gets it (``scope``)."""
    meta = dict(doc=doc, unit=unit, parse=parse, choices=choices, scope=scope, **kw)
    return field(default=default, metadata=meta)


_MPC = MPCSettings  # its field defaults are the defaults of the matching run settings


@dataclass(frozen=True)
class RunConfig:
    """Every setting of a run (launch.py's flags: ``--name-with-dashes``)."""

    robot: str = setting("rov0", "robot name: every key is dmpc/<robot>/...", parse=check_robot)
    controller: str = setting(
        registry.DISTRIBUTED,
        "control scheme: the distributed MPC, or a baseline in one process",
        choices=tuple(registry.SCHEMES),
    )
    dmpc: str = setting(
        _MPC.formulation,
        "DMPC formulation: the paper's (one exchange), or cooperative (several rounds)",
        choices=("paper", "coop"),
    )
    rounds: int | None = setting(
        None,
        "plan exchanges per step (unset: 5 coop combined, 3 coop mixing, 1 paper)",
        parse=int_in(1, 50),
    )
    mixing: float | None = setting(
        None,
        "alpha: new plan = alpha solution + (1 - alpha) previous (unset: min(0.5, 3/N) "
        "coop, 1 paper)",
        parse=fraction,
    )
    round_tol: float = setting(
        _MPC.round_tol,
        "the exchange stops after the first round in which no plan changed by this much "
        "(any input sample; --rounds is then the most); 0: --rounds every step",
        "N, N m",
        parse=non_negative_float,
    )
    neighbours: int = setting(
        _MPC.neighbours,
        "coop: partners' inputs each subsystem optimises with its own (applying only its "
        "own), nearest first (common/control/registry.py); 0: its own alone, 4: all peers'",
        parse=int_in(0, 4),
    )
    combine: str = setting(
        _MPC.combine,
        "coop: how a round's plans are combined: every agent computes the same combination "
        "of all best responses, the plant-wide cost never rising (docs/architecture.md), "
        "or each agent moves its own plan by --mixing of its best response",
        choices=("mixing", "subspace"),
    )
    attitude_smooth: float | None = setting(
        None,
        "the roll and pitch penalty's hinge rounded over this width (0: the hinge itself; "
        "unset: 0.01 with the combined rounds, 0 with --combine mixing and --dmpc paper)",
        "rad",
        parse=float_in(0.0, 0.1),
    )
    weights: str = setting("tuned", "MPC weight set", choices=tuple(sorted(WEIGHT_SETS)))
    target: str = setting(
        _MPC.target,
        "what the controllers track: the feasible trajectory optimised from the path, or the "
        "paper's kinematic reference",
        choices=("feasible", "kinematic"),
    )
    solver: str = setting(_MPC.solver, "subproblem solver", choices=("sqp", "ipopt"))
    reference: str = setting("helix", "'helix' or a CSV file with header t,x,y,z (s, m, NED)")
    duration: float = setting(40.0, "simulated time", "s", parse=positive_float)
    horizon: int = setting(
        _MPC.horizon, "prediction horizon N", f"samples of {DT:g} s", parse=int_in(1, 100)
    )
    disturbance: str = setting(
        "none",
        "what the environment does to the robot: none, paper (the paper's periodic body-frame "
        "forces), current:VX,VY,VZ (a uniform world-frame current, m/s) or a CSV of body-frame "
        "forces, header t,X,Y,Z,K,M,N (docs/conditions.md)",
        parse=check_disturbance,
        metavar="SPEC",
    )
    plant_params: str | None = setting(
        None,
        "the simulated robot's true parameters and thruster lag, a TOML file (unset: the "
        "controllers' model, ideal thrusters; docs/examples/)",
        metavar="FILE.toml",
    )
    sensors: str = setting(
        "ideal",
        "what the robot measures: ideal (the controllers read the true state), default (10 Hz "
        "positioning, depth, attitude, rates and Doppler velocity with white noise) or a TOML "
        "file of sensors (docs/conditions.md)",
        parse=check_sensors,
        metavar="SPEC",
    )
    seed: int = setting(0, "seed of the sensors' noise", parse=int_in(0, 2**32 - 1))
    estimator: str = setting(
        "auto",
        "the state and disturbance estimator between the sensors and the controllers: ekf, "
        "none (the controllers read the true state; sensors must be ideal), or auto: ekf "
        "unless sensors, plant and environment are all ideal",
        choices=("auto", "ekf", "none"),
    )
    clock: str = setting(
        "lockstep",
        "lockstep: the plant waits for every plan (deterministic); realtime: it ticks every "
        f"{DT:g} s of wall time and covers a late plan with the previous one, shifted",
        choices=("lockstep", "realtime"),
    )
    deadline: float = setting(
        0.8,
        "realtime: fraction of the period after the state by which plans must be in",
        parse=fraction,
    )
    plan_timeout: float = setting(
        10.0,
        "lockstep: how long the plant waits for a plan before it fails the run",
        "s",
        parse=positive_float,
    )
    startup_timeout: float = setting(
        180.0, "how long to wait for every process to be ready", "s", parse=positive_float
    )
    peer_timeout: float | None = setting(
        None,
        "how long an agent waits for a peer's plan before it uses the peer's newest, marked "
        "stale (unset: 5 s lockstep, 0.02 s realtime)",
        "s",
        parse=positive_float,
    )
    substeps: int = setting(
        10, "the plant's RK4 sub-steps per control period", parse=int_in(1, 1000)
    )
    cache_dir: str | None = setting(
        None,
        "where built solvers are kept between runs (the controllers' compiled code, the "
        "planner's window solver; unset: $DMPC_JIT_CACHE, else "
        "~/.cache/transformer-dmpc/jit)",
    )
    flush_interval: float = setting(
        0.5,
        "the recorder flushes the MCAP at least this often (what a SIGKILL loses)",
        "s",
        parse=float_in(0.01, 1.0),
    )
    faults: str | None = setting(
        None,
        "testing aid: seeded faults on the plant's and controllers' outgoing messages, e.g. "
        "'plan/*:drop=0.1,delay=0.05@1' (docs/failures.md)",
        metavar="SPEC",
    )
    fault_seed: int = setting(0, "seed of the fault injector", parse=int)
    slow: str | None = setting(
        None,
        "testing aid: CONTROLLER holds back its final plan by MS milliseconds every EVERY-th step",
        metavar="CONTROLLER:MS:EVERY",
    )
    secure: str | None = setting(
        None,
        "mutual TLS on every link and deny-by-default access rules at the router, with the "
        "certificates in DIR ('launch.py certs --out DIR'; docs/deployment.md)",
        metavar="DIR",
        parse=lambda text: os.path.abspath(text),  # the children run in the project's folder
    )
    freeze: str | None = setting(
        None,
        "testing aid: the main loop of ROLE blocks for good at sim time T while its Zenoh "
        "session runs (a deadlock; its first attempt only)",
        metavar="ROLE@T",
    )
    out: str | None = setting(
        None, "run directory (unset: runs/<timestamp>)", scope=LAUNCH, metavar="DIR"
    )
    quiet: bool = setting(False, "no progress bar", scope=LAUNCH)
    remote: str | None = setting(
        None,
        "roles that run on other hosts ('launch.py join --roles ...' there): the run starts "
        "without them and waits for them (controllers, the estimator, the planner)",
        scope=LAUNCH,
        metavar="ROLE[,ROLE...]",
    )
    foxglove: str | None = setting(
        None,
        "serve the run live to the Foxglove app on [HOST:]PORT (WebSocket, host default "
        "127.0.0.1), from a viewer process; it keeps serving after the run until Ctrl-C",
        parse=address,
        scope=LAUNCH,
        metavar="[HOST:]PORT",
    )
    restarts: int = setting(
        3,
        "times a controller or the recorder that dies or hangs is restarted before the run fails",
        parse=int_in(0, 100),
        scope=LAUNCH,
    )
    priorities: str = setting(
        "on",
        "scheduling tiers: plant, controllers and router first, the recorder next, a process "
        "warming up last (docs/realtime.md); off: all at launch.py's",
        choices=("on", "off"),
        scope=LAUNCH,
    )
    rt_priority: int | None = setting(
        None,
        "SCHED_FIFO priority P of the control tier (needs root or CAP_SYS_NICE); 0: nice "
        "-10 instead; unset: FIFO 10 with --clock realtime when permitted, else nice -10",
        parse=int_in(0, 99),
        scope=LAUNCH,
        metavar="P",
    )

    # -- values that follow from others (computed here only) ---------------------------
    @property
    def exchange_rounds(self) -> int:
        return self.rounds or default_rounds(self.dmpc, self.combine)

    @property
    def mixing_alpha(self) -> float:
        return self.mixing or default_mixing(self.dmpc, self.horizon)

    @property
    def peer_wait_s(self) -> float:
        return self.peer_timeout or (0.02 if self.clock == "realtime" else 5.0)

    def effective(self) -> dict:
        """The values that follow from the settings (for the summary and the recording)."""
        return {
            "rounds": self.exchange_rounds,
            "mixing": self.mixing_alpha,
            "attitude_smooth": self.attitude_smooth
            if self.attitude_smooth is not None
            else default_attitude_smooth(self.dmpc, self.combine),
            "peer_timeout_s": self.peer_wait_s,
            "controllers": list(self.controllers),
        }

    @property
    def controllers(self) -> tuple:
        """The names of the scheme's controllers (one process each)."""
        return tuple(c.name for c in registry.scheme(self.controller))

    @property
    def steps(self) -> int:
        return int(round(self.duration / DT))

    def mpc_settings(self) -> MPCSettings:
        """The controllers' MPC settings of this run (validated)."""
        return MPCSettings(
            horizon=self.horizon,
            formulation=self.dmpc,
            rounds=self.exchange_rounds,
            mixing=self.mixing_alpha,
            neighbours=self.neighbours,
            round_tol=self.round_tol,
            combine=self.combine,
            attitude_smooth=self.attitude_smooth,
            weights=WEIGHT_SETS[self.weights],
            target=self.target,
            solver=self.solver,
            jit_cache=self.cache_dir,
        ).validate()

    @property
    def remote_roles(self) -> tuple[str, ...]:
        """``remote`` as a tuple of roles (checked by ``validate``)."""
        return tuple(r for r in (self.remote or "").split(",") if r)

    def freeze_plan(self) -> tuple | None:
        """``freeze`` as (role, t), or None; ValueError on a bad spec."""
        from common.bus.keys import ROLES
        from common.process.heartbeat import parse_freeze

        return parse_freeze(self.freeze, ROLES)

    def slow_plan(self) -> tuple | None:
        """``slow`` as (controller, ms, every), or None; ValueError on a bad spec."""
        return parse_slow(self.slow)

    @property
    def estimating(self) -> bool:
        """Whether the run has an estimator (``estimator`` resolved: auto is ekf unless the
        sensors, the plant and the environment are all ideal)."""
        if self.estimator == "auto":
            ideal = self.sensors == "ideal" and self.plant_params is None
            return not (ideal and self.disturbance == "none")
        return self.estimator == "ekf"

    def validate(self) -> RunConfig:
        """Check what one flag cannot check alone; ValueError with a one-line reason."""
        if self.estimator == "none" and self.sensors != "ideal":
            raise ValueError(
                "--estimator none needs --sensors ideal (the controllers would read the truth)"
            )
        self.slow_plan()
        self.freeze_plan()
        movable = (
            set(self.controllers) | {"planner"} | ({"estimator"} if self.estimating else set())
        )
        stray = [r for r in self.remote_roles if r not in movable]
        if stray or len(set(self.remote_roles)) != len(self.remote_roles):
            raise ValueError(
                f"invalid --remote {self.remote!r}: roles of this run that may run elsewhere "
                f"are {', '.join(sorted(movable))}, each once (the plant and the recorder stay "
                "with launch.py)"
            )
        parse_faults(self.faults)
        load_plant_params(self.plant_params)
        if self.rt_priority and self.priorities == "off":
            raise ValueError("--rt-priority needs --priorities on")
        if self.duration < 10 * DT:
            raise ValueError(f"--duration must be at least {10 * DT:g} s")
        return self

    def as_dict(self, scopes=(RUN, LAUNCH)) -> dict:
        """The settings of ``scopes`` by name: all for summary.json's ``config``, the run's
        for the recording's metadata (what every process got)."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.metadata["scope"] in scopes
        }

    def replace(self, **kw) -> RunConfig:
        return dataclasses.replace(self, **kw)


FIELDS = dataclasses.fields(RunConfig)


def flag(f: dataclasses.Field) -> str:
    return "--" + f.name.replace("_", "-")


def add_arguments(parser: argparse.ArgumentParser, scopes=(RUN, LAUNCH)) -> None:
    """The flags of the settings of ``scopes``, each with its doc, unit and default."""
    g = parser.add_argument_group("run settings")
    for f in FIELDS:
        m = f.metadata
        if m["scope"] not in scopes:
            continue
        unit = f"; {m['unit']}" if m["unit"] else ""
        default = "" if f.default is None else f" (default {f.default}{unit})"
        help_ = (m["doc"] + (default or (f" ({m['unit']})" if m["unit"] else ""))).replace(
            "%", "%%"
        )
        if f.type == "bool":
            g.add_argument(flag(f), action="store_true", default=f.default, help=help_)
            continue
        kw = {"metavar": m["metavar"]} if "metavar" in m else {}
        kw.update(type=_one_line(m["parse"] or str), choices=m["choices"], default=f.default)
        g.add_argument(flag(f), help=help_, **kw)


def _one_line(parse):
    """``parse`` with its ValueError's own message as argparse's (one line, exit 2)."""

    def read(text: str):
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    read.__name__ = getattr(parse, "__name__", "value")
    return read


def from_args(args: argparse.Namespace, scopes=(RUN, LAUNCH)) -> RunConfig:
    """The RunConfig of flags parsed by a parser with the settings of ``scopes`` (the
    others keep their default)."""
    kw = {f.name: getattr(args, f.name) for f in FIELDS if f.metadata["scope"] in scopes}
    return RunConfig(**kw)


def child_argv(cfg: RunConfig) -> list[str]:
    """The flags that give a process started by launch.py the run's settings: every
    ``run`` setting that differs from its default."""
    argv = []
    for f in FIELDS:
        value = getattr(cfg, f.name)
        if f.metadata["scope"] != RUN or value == f.default:
            continue
        argv += [flag(f)] if f.type == "bool" else [flag(f), str(value)]
    return argv


def parse_slow(text: str | None):
    """'yaw:90:10' -> ('yaw', 90.0, 10); None -> None; ValueError on anything else."""
    if not text:
        return None
    parts = text.split(":")
    try:
        name, ms, every = parts[0], float(parts[1]), int(parts[2])
    except (IndexError, ValueError):
        raise ValueError(f"--slow expects CONTROLLER:MS:EVERY, got {text!r}") from None
    if name not in registry.NAMES or not (ms > 0) or every < 1 or len(parts) != 3:
        raise ValueError(
            f"--slow expects CONTROLLER:MS:EVERY with a controller, MS > 0, EVERY >= 1, "
            f"got {text!r}"
        )
    return name, ms, every


def markdown_table() -> str:
    """The settings as a Markdown table (docs/cli.md holds it; a test keeps it current)."""
    rows = ["| flag | default | unit | scope | meaning |", "|---|---|---|---|---|"]
    for f in FIELDS:
        m = f.metadata
        choices = f" ({', '.join(m['choices'])})" if m["choices"] else ""
        default = "unset" if f.default is None else f"`{f.default}`"
        doc = m["doc"].replace("|", "\\|") + choices
        rows.append(f"| `{flag(f)}` | {default} | {m['unit']} | {m['scope']} | {doc} |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(markdown_table())
