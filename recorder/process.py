"""The recorder process: subscribe to ``dmpc/<robot>/**`` and write it all to one MCAP.

It declares its liveliness token once it records, finishes the file and exits 0 on the
plant's ``finished`` event, on SIGINT and on SIGTERM. After the plant's end it records on
until every other process of the run has left (its liveliness token gone: what it
published is in), at most ``LAST_WORDS_S``, then ``LINGER_S`` more. The recording's
``dmpc.run`` metadata holds the robot and the run's settings (``common.config.RunConfig``),
as launch.py passed them.
"""

from __future__ import annotations

import os
import time

from common import runfile
from common.bus import codec
from common.bus.keys import Keys
from common.config import RUN
from common.model.plant_params import load_plant_params
from common.process import heartbeat
from common.process.lifecycle import ProcessConfig, log, node_process, process_parser
from common.recording.mcap_io import McapRecorderWriter

from .core import ROLE, Recorder

#: seconds recorded after the plant's finished event at most, waiting for the others to
#: leave: the estimator's final state and everyone's final counts follow the plant's end
#: by milliseconds on an idle machine, by more than a second on a loaded one
LAST_WORDS_S = 15.0
#: seconds recorded once they have left (or the wait timed out), for messages in flight
LINGER_S = 0.3
#: a recorder that has known the plant and sees no plant token for this long takes the run
#: as ended (a restarted recorder may have missed the finished event), s
PLANT_GONE_S = 2.0


def build_parser():
    """The command line: the role, the file, the run's settings, the Zenoh flags."""
    description = "Record every message of a run to MCAP, with the Foxglove topics derived from it."
    ap = process_parser(ROLE, description, [ROLE])
    ap.add_argument(
        "--out", required=True, metavar="FILE.mcap", help="the MCAP file to write (overwritten)"
    )
    return ap


def check_out(out: str) -> str:
    """The MCAP file to write; ValueError (one line) if it cannot be."""
    out_dir = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(out_dir):
        raise ValueError(f"--out: directory {out_dir} does not exist")
    if os.path.isdir(out):
        raise ValueError(f"--out: {out} is a directory")
    return out


def run_metadata(config: ProcessConfig) -> dict:
    """The recording's metadata (str -> str): the robot, its keys, the run's settings."""
    cfg = config.run
    return {
        "robot": cfg.robot,
        "keys": Keys(cfg.robot).all,
        "recorder_start_ns": str(time.time_ns()),
        # log_time is simulated time, publish_time the receive time (docs/contract.md)
        "log_time": "simulated",
        "config": codec.encode(cfg.as_dict(scopes=(RUN,))).decode(),
        "effective": codec.encode(cfg.effective()).decode(),
        "provenance": codec.encode(runfile.provenance()).decode(),
    }


class PlantWatch:
    """Whether the plant has gone: its liveliness token absent for ``PLANT_GONE_S`` after
    it was seen (a restarted recorder counts it as seen: the run had one)."""

    def __init__(self, node, restarted: bool):
        self.node, self.seen, self.since, self.gone = node, restarted, None, False

    def __call__(self) -> bool:
        if "plant" in self.node.alive():
            self.seen, self.since = True, None
        elif self.seen:
            self.since = self.since or time.monotonic()
            self.gone = time.monotonic() - self.since >= PLANT_GONE_S
        return self.gone


def run(config: ProcessConfig) -> int:
    """Record until the plant's finished event, SIGINT or SIGTERM; 0 on success."""
    out = check_out(config.args.out)
    cfg = config.run
    try:
        writer = McapRecorderWriter(out, metadata=run_metadata(config))
    except OSError as exc:
        raise ValueError(f"cannot create {out}: {exc.strerror or exc}") from None
    geometry = load_plant_params(cfg.plant_params).robot.geometry  # the simulated thrusters
    recorder = Recorder(Keys(cfg.robot), writer, cfg.flush_interval, geometry)
    started = time.monotonic()
    try:
        with node_process(ROLE, cfg.robot, config.zenoh, clock=cfg.clock) as (node, stop):
            node.subscribe(node.keys.all, recorder.on_sample)
            recorder.start()
            node.declare_ready()
            log(ROLE, f"recording {node.keys.all} to {out}")
            ended = PlantWatch(node, restarted=heartbeat.attempt() > 0)
            while not (stop or recorder.finished.wait(0.1) or ended()):
                pass
            # the others' last words (the final state, final counts, faults injected)
            # follow the plant's finished event: record until they have left
            if not stop:
                staying = node.wait_left({ROLE}, LAST_WORDS_S, abort=lambda: bool(stop))
                if staying:
                    log(ROLE, f"still running {LAST_WORDS_S:g} s after the end: {sorted(staying)}")
                stop.wait(LINGER_S)
            why = f"on {stop.signal_name}" if stop else "on the plant's finished event"
            if ended.gone and not recorder.finished.is_set():
                why = f"on the plant's end (no plant for {PLANT_GONE_S:g} s)"
    finally:
        recorder.stop()
        finish_error = finish(writer)
    if recorder.error is not None or finish_error is not None:
        error = recorder.error or finish_error
        log(ROLE, f"error writing {out}: {error!r} ({writer.message_count} messages written)")
        return 1
    r = recorder
    log(
        ROLE,
        f"finished {out} {why} after {time.monotonic() - started:.1f} s: "
        f"{writer.message_count} messages written ({r.received} received, {r.invalid} invalid "
        f"kept, {r.truncated} of them cut to their head, {r.derived} foxglove); {r.flushes} "
        f"flushes, a message waited at most {r.max_flush_lag_s:.2f} s from receipt to flushed",
    )
    return 0


def finish(writer: McapRecorderWriter):
    """Finish the file; the exception if that failed (disk full...), else None."""
    try:
        writer.finish()
    except Exception as exc:  # noqa: BLE001 - reported as one line by run
        return exc
    return None
