"""Settings declared once: every process's flags and defaults come from RunConfig."""

from __future__ import annotations

import dataclasses

import pytest

import launch
from agents.process import build_parser as agents_parser
from common import config
from common.config import LAUNCH, RUN, RunConfig, child_argv, from_args
from plant.process import build_parser as plant_parser
from recorder.process import build_parser as recorder_parser

CHILDREN = {
    "agents": (agents_parser, ["heave"]),
    "plant": (plant_parser, ["plant"]),
    "recorder": (recorder_parser, ["recorder", "--out", "x.mcap"]),
}


def test_every_setting_has_its_doc_and_a_default_of_its_type():
    for f in config.FIELDS:
        m = f.metadata
        assert m["doc"] and m["scope"] in (RUN, LAUNCH), f.name
        assert f.default is None or m["choices"] is None or f.default in m["choices"], f.name


def test_launch_defaults_are_the_dataclass_defaults():
    args = launch.build_parser().parse_args([])
    assert from_args(args) == RunConfig()
    for f in config.FIELDS:
        assert getattr(args, f.name) == f.default, f.name


@pytest.mark.parametrize("child", sorted(CHILDREN))
def test_each_process_has_the_run_settings_with_the_same_defaults(child):
    build, argv = CHILDREN[child]
    parser = build()
    args = parser.parse_args(argv)
    run_fields = [f for f in config.FIELDS if f.metadata["scope"] == RUN]
    for f in run_fields:
        assert getattr(args, f.name) == f.default, (child, f.name)
    for f in config.FIELDS:  # launch.py's own settings are not the processes'
        if f.metadata["scope"] == LAUNCH and f.name != "out":
            assert not hasattr(args, f.name), (child, f.name)


SETTINGS = RunConfig(
    controller="cmpc",
    dmpc="paper",
    rounds=2,
    mixing=0.25,
    weights="paper",
    target="kinematic",
    solver="ipopt",
    duration=12.5,
    horizon=9,
    disturbance="paper",
    clock="realtime",
    deadline=0.5,
    plan_timeout=4.0,
    startup_timeout=60.0,
    peer_timeout=0.05,
    substeps=5,
    cache_dir="/tmp/c",
    flush_interval=0.2,
    faults="plan/*:drop=0.1",
    fault_seed=7,
    slow="yaw:50:10",
    plant_params="docs/examples/heavier20.toml",
    robot="r2",
    out="/tmp/o",
    quiet=True,
    restarts=1,
    priorities="off",
)


@pytest.mark.parametrize("child", sorted(CHILDREN))
def test_a_process_started_by_launch_gets_every_run_setting(child):
    """child_argv -> the process's parser -> the same run settings (launch.py's own stay
    behind)."""
    build, argv = CHILDREN[child]
    args = build().parse_args(argv[:1] + child_argv(SETTINGS) + argv[1:])
    got = from_args(args, scopes=(RUN,))
    assert got.as_dict(scopes=(RUN,)) == SETTINGS.as_dict(scopes=(RUN,))
    assert got.out is None and got.restarts == RunConfig.restarts


def test_defaults_are_not_passed_and_values_that_follow_are_computed_once():
    assert child_argv(RunConfig()) == []
    assert RunConfig().exchange_rounds == 5 and RunConfig(dmpc="paper").exchange_rounds == 1
    assert RunConfig(combine="mixing").exchange_rounds == 3
    assert RunConfig(horizon=12).mixing_alpha == 0.25 and RunConfig(dmpc="paper").mixing_alpha == 1
    assert RunConfig(clock="realtime").peer_wait_s == 0.02 and RunConfig().peer_wait_s == 5.0
    s = SETTINGS.mpc_settings()
    assert (s.horizon, s.rounds, s.mixing, s.formulation) == (9, 2, 0.25, "paper")
    assert RunConfig().controllers == tuple(c.name for c in config.registry.SUBSYSTEMS)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--horizon", "0"], "--horizon"),
        (["--deadline", "1.5"], "--deadline"),
        (["--robot", "a b"], "invalid robot name"),
        (["--slow", "nobody:5:1"], "--slow"),
        (["--faults", "plan/*:explode=1"], "--faults"),
        (["--rt-priority", "5", "--priorities", "off"], "--rt-priority"),
    ],
)
def test_bad_settings_are_one_line_errors(flags, message, capsys):
    with pytest.raises(SystemExit) as exc:
        args = launch.build_parser().parse_args(flags)
        try:
            launch.launch_config(args)
        except ValueError as e:
            print(f"launch.py: error: {e}", file=__import__("sys").stderr)
            raise SystemExit(2) from None
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_the_config_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        RunConfig().horizon = 3
