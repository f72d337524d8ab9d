import os
import sys
import time
from pathlib import Path

import pytest

try:  # property tests: the same examples on every run (a CI failure reproduces), unless
    # asked to explore: pytest --hypothesis-profile=explore
    from hypothesis import settings

    settings.register_profile("ci", derandomize=True, database=None)
    settings.register_profile("explore", max_examples=2000)
    settings.load_profile("ci")
except ImportError:  # hypothesis is a test dependency; without it those tests fail to import
    pass

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("PYTHONPATH", str(ROOT))


#: background runs at a time, and seconds between two starts: a run's start-up (8
#: processes importing CasADi) or a third realtime loop on 2 cores starves the others' loops
#: (every controller misses its deadline: not what those tests are about)
PARALLEL_RUNS = 2
STAGGER_S = 10.0


#: the background runs' semaphore, once the session has them (for ``alone``)
runs_slots: list = []


@pytest.fixture
def alone(background):
    """For a foreground test that claims the machine's deadlines (a realtime run of its
    own): it waits for the background runs under way and none starts until it ends."""
    if not runs_slots:
        yield
        return
    slots, claim = runs_slots
    with claim:  # all slots at once: never half of them against a run that waits for the rest
        for _ in range(PARALLEL_RUNS):
            slots.acquire()
    try:
        yield
    finally:
        for _ in range(PARALLEL_RUNS):
            slots.release()


@pytest.fixture(autouse=True)
def _beside_the_runs(request):
    """A realtime test of its own (not a background run's, not ``alone``) takes one of the
    background runs' slots while it runs, so that it never runs beside an exclusive run:
    found on CI, a fuzzed run that must keep every deadline missed 64 while foreground
    tests launched runs of their own beside it."""
    names = request.fixturenames
    if (
        request.node.get_closest_marker("realtime") is None
        or "background" in names
        or "alone" in names
    ):
        yield
        return
    request.getfixturevalue("background")
    slots, claim = runs_slots
    with claim:
        slots.acquire()
    try:
        yield
    finally:
        slots.release()


@pytest.fixture(scope="session")
def background(request, tmp_path_factory):
    """The background runs (tests/background.py) that the selected tests use, started at
    the first use in declaration order, ``PARALLEL_RUNS`` at a time, ``STAGGER_S`` apart;
    waited for at the end of the session."""
    import threading

    from background import REGISTRY, BackgroundRun

    wanted = {item.name.split("[")[0] for item in request.session.items}
    picked = {name: sc for name, sc in REGISTRY.items() if wanted & set(sc["users"])}
    runs = {
        name: BackgroundRun(name, tmp_path_factory.mktemp(name), sc["args"], sc["drive"])
        for name, sc in picked.items()
    }
    slots = threading.Semaphore(PARALLEL_RUNS)
    claim = threading.Lock()  # held while taking several slots (an exclusive run, ``alone``)

    def release(n):
        for _ in range(n):
            slots.release()

    def schedule():
        # the shared runs first, side by side, then the exclusive ones one at a time: two
        # shared runs declared apart (one between exclusive ones) would each run alone
        order = sorted(runs, key=lambda name: picked[name]["exclusive"])
        for name in order:
            r = runs[name]
            n = (
                PARALLEL_RUNS if picked[name]["exclusive"] else 1
            )  # an exclusive run takes every slot
            with claim:
                for _ in range(n):
                    slots.acquire()
            r.on_end = lambda n=n: release(n)
            r.start()
            time.sleep(STAGGER_S)

    threading.Thread(target=schedule, name="background-runs", daemon=True).start()
    runs_slots[:] = [slots, claim]
    yield runs
    for r in runs.values():
        if r.launched.is_set():
            r.join(r.timeout + 60)


# -- a slower, busier machine, on purpose -------------------------------------------------


def pytest_addoption(parser):
    parser.addoption(
        "--cpu-hog",
        type=int,
        default=0,
        metavar="N",
        help="keep N busy-loop processes (at the tests' own priority) running beside the tests for "
        "the whole session: a machine that is slower and busier than an idle one (bench/hog.py)",
    )


def pytest_configure(config):
    from bench.hog import start_hogs

    n = config.getoption("--cpu-hog")
    if n < 0:
        raise pytest.UsageError("--cpu-hog N: N must be 0 or more")
    config._cpu_hogs = start_hogs(n)
    if hasattr(config.option, "loadscopereorder"):  # xdist: files in collection order
        config.option.loadscopereorder = False  # (SLOW_FILES below)


def pytest_unconfigure(config):
    from bench.hog import stop_hogs

    stop_hogs(getattr(config, "_cpu_hogs", []))


def pytest_report_header(config):
    n = len(getattr(config, "_cpu_hogs", []))
    return (
        f"cpu hogs: {n} busy-loop process{'es' if n != 1 else ''} beside the tests" if n else None
    )


# -- the lockstep part on two workers -------------------------------------------------------

#: the slowest files of the lockstep part (``-m 'not realtime'``), about slowest first (the
#: sum of their tests' times in the README's command, 2026-12-21: docs/testing.md).
#: ``-n 2 --dist loadfile`` hands each worker a whole file at a time, in collection order:
#: started first, the slow files share the two workers out and the short ones fill the
#: gaps at the end. (xdist's default order, by number of tests, put the slowest files,
#: with few tests each, last: test_bench, test_fleet, test_lockstep_load.)
SLOW_FILES = (
    "test_launch_e2e.py",
    "test_estimator.py",
    "test_core.py",
    "test_hosts.py",
    "test_durability.py",
    "test_bench.py",
    "test_lockstep_load.py",
    "test_planner.py",
    "test_heartbeat.py",
    "test_fleet.py",
    "test_security.py",
    "test_report.py",
    "test_install.py",
    "test_replay.py",
    "test_robustness.py",
    "test_results.py",
    "test_runfile.py",
    "test_cli.py",
)


def _under_xdist(config) -> bool:
    return config.pluginmanager.hasplugin("xdist") and (
        hasattr(config, "workerinput") or getattr(config.option, "dist", "no") != "no"
    )


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(config, items):
    """Under xdist, the slow files first (``SLOW_FILES``), each file's tests in their own
    order, the others after them as collected."""
    if not _under_xdist(config):
        return
    rank = {name: i for i, name in enumerate(SLOW_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
