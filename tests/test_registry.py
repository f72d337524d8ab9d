"""The controller registry: one declaration per controller, read by every part of the
system; a controller added through it (the PD baseline) runs across processes."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.bus.keys import CONTROLLERS, Keys
from common.bus.messages import PLAN, MessageError
from common.bus.transport import Inbox
from common.control import registry
from common.model.params import DT, RobotParams
from plant.book import PlanBook

ROOT = Path(__file__).resolve().parents[1]
N = 6
P = RobotParams()


def code_strings(path: Path):
    """(line, text) of every string constant in a module's code, docstrings left out."""
    tree = ast.parse(path.read_text())
    docs = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                docs.add(id(body[0].value))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            yield node.lineno, node.value


def test_no_code_outside_the_registry_names_a_subsystem():
    """The subsystems are named once: in the registry (tests aside). Documentation (this
    project's docstrings, comments, docs/) may name them; code may not."""
    names = set(registry.SUBSYSTEM_NAMES)
    allowed = {ROOT / "common" / "control" / "registry.py"}
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if (
            rel.parts[0] in ("tests", ".venv", "runs", "build", "dist")
            or "node_modules" in rel.parts
        ):
            continue
        if path in allowed:
            continue
        for line, text in code_strings(path):
            # a name in code: the string itself, or a key or a list of names ending in one
            last = text.replace(",", "/").replace(":", "/").split("/")
            if text.strip() in names or (len(last) > 1 and set(last) & names):
                found.append(f"{rel}:{line}: {text[:60]!r}")
    assert not found, "\n".join(found)


def test_every_part_reads_the_registry():
    assert CONTROLLERS == registry.NAMES
    assert set(registry.SCHEMES) == {c.scheme for c in registry.CONTROLLERS}
    dmpc = registry.SCHEMES[registry.DISTRIBUTED]
    # the distributed scheme's controllers decide the five inputs, one each, once
    assert sorted(i for c in dmpc for i in c.inputs) == list(range(5))
    assert all(len(c.inputs) == 1 and c.exchanges and c.velocity is not None for c in dmpc)
    for name in registry.NAMES:
        assert Keys("r").plan(name) == f"dmpc/r/plan/{name}"
        assert registry.peers_of(name) == tuple(
            c.name
            for c in registry.SCHEMES[registry.controller(name).scheme]
            if c.name != name and c.exchanges
        )


def plan_msg(name: str, u) -> dict:
    return {
        "seq": 3,
        "t": 3 * DT,
        "stamp_ns": 1,
        "controller": name,
        "round": 0,
        "final": True,
        "u": u,
        "x_pred": [[0.0] * 12] * (N + 1),
        "solve_ms": 1.0,
        "status": "ok",
        "iterations": 1,
        "peer_seq": {},
        "stale": False,
    }


@pytest.mark.parametrize("name", registry.NAMES)
def test_a_plan_in_its_controllers_shape_passes_and_any_other_is_refused(name):
    """The message check and the plant's plan book take a plan's shape and limits from
    the registry: the right shape within the limits passes, one sample more or an input
    beyond its limit does not."""
    c = registry.controller(name)
    umax = np.asarray(P.tau_max)[list(c.inputs)]
    shape = c.plan_shape(N)
    good = (
        np.broadcast_to(0.9 * umax, shape).tolist()
        if len(shape) > 1 or c.plan == "sample"
        else [0.9 * float(umax[0])] * N
    )
    PLAN.validate(plan_msg(name, good))
    book = PlanBook(Inbox(), [name], N, P.tau_max)
    book.check_inputs(name, good)
    beyond = np.array(good, dtype=float) * 2
    with pytest.raises(MessageError):
        PLAN.validate(plan_msg(name, beyond.tolist()))
    longer = good + good[:1]
    with pytest.raises(MessageError):
        book.check_inputs(name, longer)


def test_the_pd_baseline_tracks_the_target_in_process():
    """The PD core alone on the helix's feasible target (ideal model, perfect state, 20 s):
    with the target's inputs fed forward it stays on it (0.011 cm at most measured,
    2026-12-21)."""
    from agents.core import RefWindow
    from common.model.params import INITIAL_STATE
    from common.reference.path import HelixPath
    from common.reference.run import build_run_reference
    from plant.core import PlantSimulator

    ref = build_run_reference(P, HelixPath(), INITIAL_STATE, DT, 20.0, N, "feasible", None)
    pd = registry.controller("pd").build(P, None)
    sim = PlantSimulator(P, INITIAL_STATE, DT, 10)
    err = []
    for k in range(ref.steps):
        plan = pd.plan(k, sim.x, RefWindow(*ref.window(k)))
        sim.step(plan.u, k * DT)
        err.append(np.linalg.norm(sim.x[:3] - ref.x_target[k + 1, :3]))
    assert max(err) < 0.00025, max(err)


def test_a_controller_added_through_the_registry_runs_across_processes(tmp_path):
    """launch.py --controller pd: the plant, the PD process and the recorder over Zenoh; the
    recording holds the PD's plans and the plant applied them over the whole run."""
    out = tmp_path / "pd"
    cmd = [sys.executable, "launch.py", "--controller", "pd", "--duration", "8", "--quiet"]
    proc = subprocess.run(
        cmd + ["--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "pd" and summary["config"]["controller"] == "pd"
    assert summary["steps"] == 80 and summary["deadline_misses"] == 0
    from common.recording.mcap_io import read_run

    run = read_run(out)
    plans = [m for m in run.messages(valid_only=True) if m.topic == Keys().plan("pd")]
    assert len(plans) == 80
    config = json.loads(run.metadata["dmpc.run"]["config"])  # the run's settings, recorded
    assert config == {k: v for k, v in summary["config"].items() if k in config}
    assert config["controller"] == "pd" and config["duration"] == 8.0


def test_neighbours_means_that_many_partners_up_to_all_four_peers():
    """Each subsystem lists all four peers as partners, nearest first, and ``--neighbours
    k`` makes it optimise its own input and its first k partners' (4: all five)."""
    from agents.core import SUBSYSTEMS, SubsystemAgent
    from common.control.settings import MPCSettings

    for c in registry.SUBSYSTEMS:
        assert sorted(c.partners) == sorted(registry.peers_of(c.name)), c.name
    for k in range(5):
        agent = SubsystemAgent("surge", RobotParams(), MPCSettings(neighbours=k, jit=False))
        partners = registry.controller("surge").partners[:k]
        assert agent.rows == [0] + [SUBSYSTEMS[p].input_index for p in partners], k
    with pytest.raises(ValueError, match="neighbours must be in 0..4"):
        MPCSettings(neighbours=5).validate()
