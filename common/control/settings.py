"""Controller tuning, kept apart from the physical parameters."""

from __future__ import annotations

from dataclasses import dataclass, replace

from common.model.params import DT


@dataclass(frozen=True)
class Weights:
    """Diagonal MPC weights on the 12-state error and the 5 actuated inputs.

    ``Q`` stage and ``P`` terminal weights are ordered as the state
    [x, y, z, phi, theta, psi, u, v, w, p, q, r] (1/m^2, 1/rad^2, s^2/m^2, s^2/rad^2);
    ``R`` on [X, Z, K, M, N] (1/N^2, 1/(N m)^2). If ``deviation`` the input cost is on
    ``u - u_ref`` (the feasible reference's inputs), else on ``u`` as in the paper.
    """

    Q: tuple
    R: tuple
    P: tuple
    deviation: bool = True


#: The paper's Section 5.1 weights (the extraction shows "10 5", "10 4": read as 1e5, 1e-4).
PAPER_WEIGHTS = Weights(
    Q=(1e5,) * 3 + (1e2,) * 3 + (10.0,) * 6,
    R=(1e-4,) * 5,
    P=(1e3,) * 3 + (1e2,) * 3 + (10.0,) * 6,
    deviation=False,
)
#: The default weights for tracking the feasible reference: the paper's stage weights on
#: position and velocity, a heavier terminal weight on position, a light weight on
#: attitude, and an input cost on the deviation from the reference's inputs. The attitude
#: weight is light because a disturbance moves the attitude the robot needs away from the
#: target's (the sway force is only countered by rolling or turning): at the paper's 1e2
#: the MPC trades position for attitude and a 20 % heavier robot with its disturbance
#: estimated still keeps a 1.5 cm offset; at 1 it keeps 0.06 cm. In the ideal world the
#: two track alike (0.029 cm RMS).
TUNED_WEIGHTS = Weights(
    Q=(1e5,) * 3 + (1.0,) * 3 + (10.0,) * 6,
    R=(1e-2,) * 5,
    P=(1e6,) * 3 + (1.0,) * 3 + (10.0,) * 6,
    deviation=True,
)
WEIGHT_SETS = {"paper": PAPER_WEIGHTS, "tuned": TUNED_WEIGHTS}


@dataclass(frozen=True)
class MPCSettings:
    """Settings of every MPC controller in a run (the same for all five subsystems)."""

    horizon: int = 6  #: prediction horizon N, samples
    dt: float = DT  #: sampling period delta, s
    substeps: int = (
        1  #: RK4 steps per sample in the prediction model (one is accurate to ~1e-5 here)
    )
    formulation: str = "coop"  #: "paper" (Section 4, Algorithm 1) or "coop"
    #: plan exchanges per step (coop); the paper's scheme uses 1; None: default_rounds
    rounds: int | None = None
    mixing: float | None = (
        None  #: alpha: new plan = alpha solution + (1 - alpha) previous; None: default_mixing
    )
    #: coop: how a round's plans are combined: "subspace" (every agent computes the same
    #: combination of all best responses and the steps before, the plant-wide cost never
    #: rising: ``agents.combine``; on the heavier robot under the paper's force, with five
    #: rounds and the kink rounded, within 1.1 times the CMPC, docs/architecture.md) or
    #: "mixing" (each agent moves its own plan by ``mixing`` of its best response: 2.2
    #: times the CMPC's error after 10 s there)
    combine: str = "subspace"
    #: coop: how many partners' inputs each subsystem optimises with its own (it applies
    #: only its own; ``common.control.registry``'s ``partners``); 0: its own alone
    neighbours: int = 1
    #: the exchange stops after the first round in which no plan changed by this much or
    #: more (N or N m, any sample) from its previous round's (``agents.rounds``); 0: never
    #: early, ``rounds`` every step. Measured in process (40 s helix, ``docs/speed.md``):
    #: at 0.01 the ideal run takes 1.3 rounds a step, not 3, and tracks as with 3 (0.0193
    #: cm RMS); under the paper's disturbance the plans keep changing, it takes 3 rounds,
    #: and tracks exactly as with 3 (0.85 cm); at 0.03 that is 1.04 cm, at 1 N 0.91 cm
    #: and 2.9 cm on a robot 20 % heavier than its model (1.8 cm with 3 rounds)
    round_tol: float = 0.01
    #: the roll and pitch penalty's hinge rounded over this width, rad (0: the hinge
    #: itself; ``agents.core.ProblemBuilder``). Measured in process (python -m
    #: bench.convergence): the combined rounds' worst gap to the CMPC's optimum after 10
    #: rounds 4.7e-5 against 1.7e-2 with the hinge; the rounds stalled on the kink. None:
    #: ``ATTITUDE_SMOOTH`` with the combined rounds; 0 with the mixed rounds (rounded, five
    #: mixed rounds left the target by 4.6 cm at alpha = 0.5) and in the paper's scheme
    attitude_smooth: float | None = None
    weights: Weights = TUNED_WEIGHTS
    target: str = "feasible"  #: "feasible" (trajectory optimisation) or "kinematic" (paper)
    solver: str = "sqp"  #: "sqp" (Gauss-Newton + DAQP) or "ipopt"
    max_iter: int = 8  #: SQP iterations per solve
    jit: bool = True  #: compile the subsystem problems to C (cached between runs)
    #: IPOPT's NLP functions compiled to C too (``agents.solver.IpoptSolver``): the
    #: benchmark's fair comparison; off, IPOPT evaluates them in CasADi's interpreter
    ipopt_compiled: bool = False
    #: where the compiled code is kept (None: $DMPC_JIT_CACHE, else the user cache)
    jit_cache: str | None = None

    def __post_init__(self):
        if self.rounds is None:
            object.__setattr__(self, "rounds", default_rounds(self.formulation, self.combine))
        if self.attitude_smooth is None:
            smooth = default_attitude_smooth(self.formulation, self.combine)
            object.__setattr__(self, "attitude_smooth", smooth)
        if self.mixing is None:
            object.__setattr__(self, "mixing", default_mixing(self.formulation, self.horizon))

    @property
    def combined(self) -> bool:
        """Whether the rounds are combined (``agents.combine``): the cooperative scheme's
        with ``combine`` "subspace". The paper's scheme exchanges once, as its Algorithm 1
        does, whatever ``combine`` says."""
        return combines(self.formulation, self.combine)

    def validate(self) -> MPCSettings:
        """Raise ValueError with a one-line reason if a setting is out of range."""
        if not (1 <= self.horizon <= 100):
            raise ValueError(f"horizon must be in 1..100, got {self.horizon}")
        if not (self.dt > 0):
            raise ValueError(f"dt must be positive, got {self.dt}")
        if self.formulation not in ("paper", "coop"):
            raise ValueError(f"formulation must be 'paper' or 'coop', got {self.formulation!r}")
        if not (1 <= self.rounds <= 50):
            raise ValueError(f"rounds must be in 1..50, got {self.rounds}")
        if not (0.0 < self.mixing <= 1.0):
            raise ValueError(f"mixing must be in (0, 1], got {self.mixing}")
        if not (0.0 <= self.attitude_smooth <= 0.1):
            raise ValueError(f"attitude_smooth must be in 0..0.1 rad, got {self.attitude_smooth}")
        if self.combine not in ("mixing", "subspace"):
            raise ValueError(f"combine must be 'mixing' or 'subspace', got {self.combine!r}")
        if not (self.round_tol >= 0.0):
            raise ValueError(f"round_tol must be >= 0, got {self.round_tol}")
        if not (0 <= self.neighbours <= 4):
            raise ValueError(f"neighbours must be in 0..4, got {self.neighbours}")
        if self.target not in ("feasible", "kinematic"):
            raise ValueError(f"target must be 'feasible' or 'kinematic', got {self.target!r}")
        if self.solver not in ("sqp", "ipopt"):
            raise ValueError(f"solver must be 'sqp' or 'ipopt', got {self.solver!r}")
        for name in ("Q", "P"):
            w = getattr(self.weights, name)
            if len(w) != 12 or min(w) < 0:
                raise ValueError(f"weights.{name} must be 12 non-negative numbers")
        if len(self.weights.R) != 5 or min(self.weights.R) <= 0:
            raise ValueError("weights.R must be 5 positive numbers")
        return self

    def with_(self, **kw) -> MPCSettings:
        return replace(self, **kw)


#: the default rounding of the attitude penalty's kink with the combined rounds, rad
#: (``MPCSettings.attitude_smooth``)
ATTITUDE_SMOOTH = 0.01


def combines(formulation: str, combine: str) -> bool:
    """Whether ``formulation`` with ``combine`` combines its rounds (``agents.combine``)."""
    return formulation == "coop" and combine == "subspace"


def default_attitude_smooth(formulation: str, combine: str = "subspace") -> float:
    """The attitude penalty's rounding unless set: ``ATTITUDE_SMOOTH`` with the combined
    rounds, the hinge itself (0) with the mixed ones and in the paper's scheme."""
    return ATTITUDE_SMOOTH if combines(formulation, combine) else 0.0


def default_rounds(formulation: str, combine: str = "subspace") -> int:
    """The default number of plan exchanges per step: one in the paper's scheme (its
    Algorithm 1); five combined rounds in the cooperative one (measured in process, 40 s,
    the paper's force, exact sensors, estimator on, RMS from when the robot joined the
    path: three track 1.14 times the CMPC's error on the robot 20 % heavier than its model
    and 1.13 times on the nominal one, five 1.06 and 0.98 times; across processes five
    took 41 ms a step p50, 60 ms p99 beside a CPU hog, no deadline missed, realtime,
    30 s); three mixed rounds (``--combine mixing``), as the mixed rounds had by default."""
    if formulation == "paper":
        return 1
    return 5 if combines(formulation, combine) else 3


def default_mixing(formulation: str, horizon: int) -> float:
    """The default alpha. The paper's scheme does not mix (1). The cooperative scheme is a
    Jacobi iteration between five agents whose coupling grows with the horizon: measured
    on the helix, alpha = 0.5 is stable up to N = 10 and rolls the robot over from N = 15,
    while 0.2-0.3 is stable to N = 30 but rejects the paper's disturbance less well
    (4.7 cm against 3.2 cm RMS at N = 6). Hence min(0.5, 3 / N)."""
    return 1.0 if formulation == "paper" else min(0.5, 3.0 / horizon)


def paper_settings(**kw) -> MPCSettings:
    """The paper's DMPC: Section 4 formulation, one exchange, its weights and reference."""
    base = MPCSettings(
        formulation="paper", rounds=1, mixing=1.0, weights=PAPER_WEIGHTS, target="kinematic"
    )
    return replace(base, **kw)
