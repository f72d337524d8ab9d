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


#: seconds between the starts of two background runs
STAGGER_S = 6.0


@pytest.fixture(scope="session")
def background(request, tmp_path_factory):
    """The background runs (tests/background.py) that the selected tests use, started at
    the first use, ``STAGGER_S`` apart so that their start-ups (8 processes importing
    CasADi and loading compiled code) do not starve each other's realtime loops; waited
    for at the end of the session."""
    from background import REGISTRY, BackgroundRun

    wanted = {item.name.split("[")[0] for item in request.session.items}
    runs = {}
    for name, sc in REGISTRY.items():
        if wanted & set(sc["users"]):
            runs[name] = BackgroundRun(name, tmp_path_factory.mktemp(name), sc["args"], sc["drive"])
            runs[name].start()
            time.sleep(STAGGER_S)
    yield runs
    for r in runs.values():
        r.join(r.timeout + 60)
