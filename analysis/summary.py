"""The run summary, computed from the recording alone (contract: summary.json fields)."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from common.bus.keys import SUPERVISORS, kind_of, parse_key
from common.tracking import error_windows, join_time, stats

#: the estimation error is measured over t >= this (the estimator's start-up excluded), s
SETTLE_TIME_S = 10.0


def percentiles(values) -> dict:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {
        "p50": float(np.percentile(v, 50)),
        "p99": float(np.percentile(v, 99)),
        "max": float(v.max()),
        "n": int(v.size),
    }


def position_errors(states: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(t, |p - p_ref|) of the recorded states (or truths), in time order, m."""
    states = sorted(states, key=lambda s: s["t"])
    t = np.array([s["t"] for s in states], dtype=float)
    e = np.array(
        [float(np.linalg.norm(np.subtract(s["eta"][:3], s["eta_ref"][:3]))) for s in states]
    )
    return t, e


def tracking_errors(states: list[dict]) -> dict:
    """The headline figures of summary.json, from the recorded position error |p - p_ref|
    against the user's reference (``eta_ref``, the path itself): RMS and max over the whole
    run; ``joined_s``, when the robot joined the path (``common.tracking``: from then on
    within ``join_bound_m``), and the RMS and max from then on."""
    w = error_windows(*position_errors(states))
    return {
        "rms_position_error_m": w["whole"]["rms_m"],
        "max_position_error_m": w["whole"]["max_m"],
        "joined_s": w["joined_s"],
        "join_bound_m": w["join_bound_m"],
        "joined_rms_position_error_m": w["joined"]["rms_m"],
        "joined_max_position_error_m": w["joined"]["max_m"],
    }


#: the window of the "last" figures: the mean error over the run's last this many seconds
LAST_WINDOW_S = 10.0


def _window_stats(t: np.ndarray, e: np.ndarray, joined: float | None) -> dict:
    """RMS, max and mean of the errors ``e`` (m) at times ``t``, per window: ``whole`` (the
    run), ``joined`` (from ``joined``, the robot's join time: ``tracking_errors``) and
    ``last`` (the final LAST_WINDOW_S)."""

    after = t >= joined - 1e-9 if joined is not None else np.zeros_like(t, dtype=bool)
    last = t >= t[-1] - LAST_WINDOW_S - 1e-9 if t.size else np.zeros_like(t, dtype=bool)
    return {"whole": stats(e), "joined": stats(e[after]), "last": stats(e[last])}


def tracking_report(truths: list[dict], targets: dict | None) -> dict:
    """``tracking`` of summary.json, from the ground truth: the true position's error
    against the user's path (``path``) and against the controllers' target (``target``:
    ``targets``, seq -> the target's position at that step), each over every window
    (``_window_stats``), and the target's own deviation from the path (``target_vs_path``)."""
    if not truths:
        return {}
    t = np.array([d["t"] for d in truths])
    pos = np.array([d["eta"][:3] for d in truths])
    ref = np.array([d["eta_ref"][:3] for d in truths])
    e = np.linalg.norm(pos - ref, axis=1)
    joined = join_time(t, e)  # the robot's, for every window below
    out = {"path": _window_stats(t, e, joined)}
    have = np.array([d["seq"] in (targets or {}) for d in truths])
    if have.any():  # every step but the last (after it, no target is sent)
        tgt = np.array([targets[d["seq"]] for d in truths if d["seq"] in targets], dtype=float)
        pos, ref, t = pos[have], ref[have], t[have]
        out["target"] = _window_stats(t, np.linalg.norm(pos - tgt, axis=1), joined)
        out["target_vs_path"] = _window_stats(t, np.linalg.norm(tgt - ref, axis=1), joined)
    return out


def estimation_report(states: list[dict], truths: list[dict]) -> dict:
    """``estimation`` of summary.json: how far what the controllers used was from the truth,
    over t >= SETTLE_TIME_S: the position's RMS error (m) and, when the state holds the
    estimator's ``d_hat``, the disturbance estimate's RMS error per component (N, N m)
    against the true disturbance force (a current is not in it: d_hat takes a current's
    effect, the truth holds none, so this figure is then the current's equivalent force)."""
    truth = {d["seq"]: d for d in truths}
    pairs = [(s, truth[s["seq"]]) for s in states if s["seq"] in truth]
    pairs = [(s, d) for s, d in pairs if d["t"] >= SETTLE_TIME_S - 1e-9]
    if not pairs:
        return {}
    dpos = [np.linalg.norm(np.subtract(s["eta"][:3], d["eta"][:3])) for s, d in pairs]
    out = {"position_rms_m": float(np.sqrt(np.mean(np.square(dpos))))}
    dd = [np.subtract(s["d_hat"], d["disturbance"]) for s, d in pairs if "d_hat" in s]
    if dd:
        out["disturbance_rms"] = np.sqrt(np.mean(np.square(dd), axis=0)).tolist()
    return out


def hop_latencies(states, plans, thrusts) -> dict:
    """Per-hop latencies (ms) from the stamps in the messages.

    * ``state_hop``: plant publishes state k -> an agent receives it;
    * ``compute``: an agent has its inputs -> publishes its plan (solve, rollout, encode);
    * ``round_wait``: an agent published round r-1 -> has its peers' plans for round r;
    * ``plan_hop``: an agent publishes its final plan -> the plant receives it;
    * ``critical_*``: the same three along the critical path of each step (the controller
      whose final plan arrived last); they add up exactly to that step's latency.
    """
    st = {s["seq"]: s for s in states}
    by: dict = {}  # each round's plan (its round/ copy, published before its final one)
    for p in plans:
        if "ready_ns" in p:
            by.setdefault((p["seq"], p["round"], p["controller"]), p)
    out = {
        k: []
        for k in (
            "state_hop",
            "compute",
            "round_wait",
            "plan_hop",
            "critical_state_hop",
            "critical_agent",
            "critical_plan_hop",
        )
    }
    for (seq, r, c), p in by.items():
        out["compute"].append((p["stamp_ns"] - p["ready_ns"]) / 1e6)
        if r == 0 and seq in st:
            out["state_hop"].append((p["state_recv_ns"] - st[seq]["stamp_ns"]) / 1e6)
        prev = by.get((seq, r - 1, c))
        if prev is not None:
            out["round_wait"].append((p["ready_ns"] - prev["stamp_ns"]) / 1e6)
    final_of: dict = {}
    for p in plans:
        if p.get("final") and "ready_ns" in p:
            final_of.setdefault((p["seq"], p["controller"]), p)
    for th in thrusts:
        recv = th.get("plan_recv_ns") or {}
        finals = {}
        for c, t_in in recv.items():
            p = final_of.get((th["seq"], c))
            if p is not None:
                finals[c] = p
                out["plan_hop"].append((t_in - p["stamp_ns"]) / 1e6)
        if finals and not th.get("deadline_miss"):
            c = max(finals, key=lambda n: recv[n])
            p = finals[c]
            out["critical_state_hop"].append((p["state_recv_ns"] - th["state_stamp_ns"]) / 1e6)
            out["critical_agent"].append((p["stamp_ns"] - p["state_recv_ns"]) / 1e6)
            out["critical_plan_hop"].append((recv[c] - p["stamp_ns"]) / 1e6)
    return out


#: the streams of one message a step, each numbered from 0 without a gap
PER_STEP = ("state", "truth", "thrust", "reference")


def unrecorded(records) -> dict:
    """The steps missing from each per-step stream (``PER_STEP``) below
    the newest step the stream has: messages the bus lost on their way to the recorder
    ({stream: [seq, ...]}, only the streams with a gap; empty for a whole recording)."""
    seqs: dict = defaultdict(set)
    for topic, _log_ns, _pub_ns, msg in records:
        if isinstance(msg, dict) and isinstance(msg.get("seq"), int):
            kind = kind_of(topic) or topic
            if kind in PER_STEP:
                seqs[kind].add(msg["seq"])
    out = {}
    for kind in PER_STEP:
        have = seqs.get(kind)
        if have:
            missing = sorted(set(range(max(have) + 1)) - have)
            if missing:
                out[kind] = missing
    return out


def _by_kind(records) -> tuple[list, list, list, list, list, dict, list]:
    """Sort records into states, truths, thrusts, events and plans (the first copy of each
    step's state, truth, thrust or plan only), the solve times by controller and the
    target's position at each step (seq -> [x, y, z]: from each step's ``reference``; from
    the ``path`` message's target points in a recording that has no reference)."""
    states, truths, thrusts, events, plans, paths = [], [], [], [], [], []
    targets = {}
    solve = defaultdict(list)
    seen, solved = set(), set()
    for topic, _log_ns, _pub_ns, msg in records:
        if not isinstance(msg, dict):
            continue
        kind = kind_of(topic) or topic
        if kind in ("state", "truth", "thrust", "plan", "round"):
            slot = (topic, msg.get("seq"), msg.get("round"))
            if slot in seen:
                continue
            seen.add(slot)
        if kind == "state":
            states.append(msg)
        elif kind == "truth":
            truths.append(msg)
        elif kind == "thrust":
            thrusts.append(msg)
        elif kind == "event":
            events.append(msg)
        elif kind in ("plan", "round"):  # a final plan is its round's plan again
            plans.append(msg)
            name = msg.get("controller", parse_key(topic)[1])
            if (name, msg.get("seq"), msg.get("round")) not in solved:
                solved.add((name, msg.get("seq"), msg.get("round")))
                solve[name].append(msg.get("solve_ms"))
        elif kind == "path" and parse_key(topic)[1] is None:  # not a path/request
            paths.append(msg)
        elif kind == "reference" and msg.get("x_ref"):
            targets.setdefault(msg.get("seq"), msg["x_ref"][0][:3])
    if not targets and paths:
        targets = dict(enumerate(paths[0].get("target_points") or []))
    return states, truths, thrusts, events, plans, solve, targets


def summarise(records, controller: str, mcap_path: str, extra: dict | None = None) -> dict:
    """records: iterable of (topic, log_time_ns, publish_time_ns, message dict). Of several
    copies of a step's state, thrust or plan (a lockstep re-send, a duplicate or a replay
    on the bus) the first recorded counts, as the receivers take the first."""
    records = list(records)
    states, truths, thrusts, events, plans, solve, targets = _by_kind(records)
    states.sort(key=lambda s: s["seq"])
    truths.sort(key=lambda s: s["seq"])
    latency = [(th["plans_in_ns"] - th["state_stamp_ns"]) / 1e6 for th in thrusts]
    hops = hop_latencies(states, plans, thrusts)
    misses = sum(len(th.get("deadline_miss") or {}) for th in thrusts)
    finished = [e for e in events if e.get("source") == "plant" and e.get("kind") == "finished"]
    rejected = rejected_messages(events)
    out = {
        "controller": controller,
        "steps": len(thrusts),
        # the tracking errors from the ground truth (recordings from before it: the state)
        **tracking_errors(truths or states),
        "tracking": tracking_report(truths, targets),
        "estimation": estimation_report(states, truths),
        "solve_ms": {name: percentiles(v) for name, v in sorted(solve.items())},
        "step_latency_ms": percentiles(latency),
        "latency_ms": {name: percentiles(v) for name, v in hops.items()},
        "deadline_misses": misses,
        **rounds_used(plans),
        **cost_rises(plans),
        **deliveries(records, len(thrusts)),
        "saturated_steps": sum(1 for th in thrusts if th.get("saturated")),
        "unrecorded": unrecorded(records),
        "completed": bool(finished),
        "rejected_messages": rejected,
        "errors": [e["text"] for e in events if e.get("level") == "error"],
        **fault_fields(events, thrusts, plans),
        "planner": planner_report(events),
        "mcap": mcap_path,
    }
    if extra:
        out.update(extra)
    return out


def planner_report(events) -> dict:
    """``planner`` of summary.json, from the planner's events: ``failed_windows`` (windows
    replaced by their best continuation), ``replans`` (windows planned from the robot's
    state), ``path_requests`` (accepted and rejected), ``path_infeasible`` (the run's path
    asks for more force than the thrusters give: the ratio, else None)."""
    mine = [e for e in events if e.get("source") == "planner"]

    def count(kind):
        return sum(1 for e in mine if e.get("kind") == kind)

    infeasible = [e for e in mine if e.get("kind") == "path_infeasible"]
    return {
        "failed_windows": count("window_failed"),
        "replans": count("replan"),
        "path_requests": {"accepted": count("path_accepted"), "rejected": count("path_rejected")},
        "path_infeasible": (infeasible[0].get("data") or {}).get("ratio") if infeasible else None,
    }


def deliveries(records, steps: int) -> dict:
    """``deliveries_per_step``: what the bus delivered per step, by kind of key: each
    message recorded (the recorder receives them all) once for every process subscribed
    to its key (the subscriptions its ``ready`` event lists), its own publisher left out.
    launch.py's own session (the router: it reads the states and the events) has no ready
    event and is not counted. None without ready events (a recording made before them)."""
    import zenoh

    subs: dict = {}
    for topic, _log, _pub, msg in records:
        if kind_of(topic) == "event" and isinstance(msg, dict) and msg.get("kind") == "ready":
            exprs = (msg.get("data") or {}).get("subscriptions") or []
            subs[msg["source"]] = [zenoh.KeyExpr(e) for e in exprs if isinstance(e, str)]
    if not subs or steps <= 0:
        return {"deliveries_per_step": None}
    readers: dict = {}  # topic -> the roles that receive it
    by_kind: dict[str, int] = defaultdict(int)
    for topic, _log, _pub, _msg in records:
        if kind_of(topic) in ("foxglove", "recorder"):  # the recorder's own, not the bus's
            continue
        if topic not in readers:
            key, sender = zenoh.KeyExpr(topic), parse_key(topic)[1]
            readers[topic] = sum(
                1
                for role, exprs in subs.items()
                if role != sender and any(e.intersects(key) for e in exprs)
            )
        by_kind[kind_of(topic) or topic] += readers[topic]
    per_kind = {k: v / steps for k, v in sorted(by_kind.items()) if v}
    return {"deliveries_per_step": {"total": sum(per_kind.values()), "by_kind": per_kind}}


def rounds_used(plans) -> dict:
    """``rounds_used``: how many exchange rounds the steps took ({rounds: steps}, from the
    final plans' round), and ``rounds_disagree``: steps whose controllers stopped at
    different rounds (none in lockstep: they all apply the same test)."""
    final_round: dict = defaultdict(set)
    for p in plans:
        if p.get("final") and isinstance(p.get("round"), int):
            final_round[p.get("seq")].add(p["round"])
    used: dict[str, int] = defaultdict(int)
    for rounds in final_round.values():
        used[str(max(rounds) + 1)] += 1
    disagree = sum(1 for rounds in final_round.values() if len(rounds) > 1)
    return {
        "rounds_used": dict(sorted(used.items(), key=lambda kv: int(kv[0]))),
        "rounds_disagree": disagree,
    }


#: a cost is said to rise when it grows by more than this fraction (rounding aside)
COST_RISE_REL = 1e-9


def cost_rises(plans) -> dict:
    """``cost_rises``: the steps in which some controller's plant-wide cost (its plans'
    ``cost``, round by round, then its final plan's) rose from one to the next, of
    ``cost_steps``, the steps whose plans carry a cost. Combined rounds never let it rise;
    agents that mix their own plans each see it rise and fall."""
    seqs: dict = defaultdict(list)  # (controller, seq) -> [(order, cost)]
    for p in plans:
        c, k, r = p.get("cost"), p.get("seq"), p.get("round")
        if isinstance(c, (int, float)) and isinstance(r, int):
            seqs[(p.get("controller"), k)].append((r + (0.5 if p.get("final") else 0.0), c))
    risen, steps = set(), set()
    for (_, k), costs in seqs.items():
        steps.add(k)
        costs = [c for _, c in sorted(costs)]
        if any(b > a * (1 + COST_RISE_REL) + 1e-12 for a, b in zip(costs, costs[1:], strict=False)):
            risen.add(k)
    return {"cost_rises": len(risen), "cost_steps": len(steps)}


def fault_fields(events, thrusts, plans) -> dict:
    """What went wrong and how it was covered: ``restarts`` (launch.py's restart events:
    role, attempt, reason, step), ``safe_hold_steps`` (steps on which the plant's safe hold
    gave some controller's inputs, by controller) and ``solver_fallbacks`` (plans that kept
    the previous plan because the solve failed, by controller)."""
    restarts = [
        {k: (e.get("data") or {}).get(k) for k in ("role", "attempt", "reason", "step")}
        for e in events
        if e.get("source") in SUPERVISORS and e.get("kind") == "restart"
    ]
    hold: dict[str, int] = defaultdict(int)
    for th in thrusts:
        for c in th.get("fallback") or {}:
            hold[c] += 1
    failed: dict[str, int] = defaultdict(int)
    counted = set()  # each solve once (a final plan is its round's plan again)
    for p in plans:
        solve = (p.get("controller", "?"), p.get("seq"), p.get("round"))
        if str(p.get("status", "")).startswith("fallback") and solve not in counted:
            counted.add(solve)
            failed[solve[0]] += 1
    return {"restarts": restarts, "safe_hold_steps": dict(hold), "solver_fallbacks": dict(failed)}


def _counts(d) -> dict:
    """{name: n} with the non-negative integer entries of d only (a reader of a hostile
    recording trusts nothing)."""
    if not isinstance(d, dict):
        return {}
    return {
        str(k): v for k, v in d.items() if isinstance(v, int) and not isinstance(v, bool) and v >= 0
    }


def rejected_messages(events) -> dict:
    """``rejected_messages`` of summary.json: every process's rejected messages, from the
    last of its ``rejected`` events (``common.bus.rejections``: cumulative counts, by reason and
    by key; the recorder's are the invalid payloads it kept), or from a larger total in its
    ``finished`` event's ``data.rejected_messages`` (by reason; the plant's). Returns
    ``{"total", "by_reason", "by_process": {source: {"total", "by_reason", "by_key"}}}``."""
    procs: dict[str, dict] = {}
    for e in events:
        data, src = e.get("data"), e.get("source")
        if not isinstance(data, dict) or not isinstance(src, str):
            continue
        if e.get("kind") == "rejected" and isinstance(data.get("by_reason"), dict):
            by_reason, by_key = _counts(data["by_reason"]), _counts(data.get("by_key"))
        elif isinstance(data.get("rejected_messages"), dict):
            by_reason, by_key = _counts(data["rejected_messages"]), None
        else:
            continue
        old = procs.get(src)
        total = sum(by_reason.values())
        if old is not None and total < old["total"]:
            continue  # counts are cumulative: an older report
        procs[src] = {
            "total": total,
            "by_reason": by_reason,
            "by_key": by_key if by_key is not None else (old or {}).get("by_key", {}),
        }
    by_reason: dict[str, int] = defaultdict(int)
    for p in procs.values():
        for r, n in p["by_reason"].items():
            by_reason[r] += n
    return {
        "total": sum(p["total"] for p in procs.values()),
        "by_reason": dict(sorted(by_reason.items())),
        "by_process": dict(sorted(procs.items())),
    }


def _fmt(v, scale=1.0, unit=""):
    """v * scale with 3 significant digits and its unit, "-" for None (format_table's cells)."""
    return "-" if v is None else f"{v * scale:.3g}{unit}"


def _fault_lines(summary: dict) -> list[str]:
    """format_table's rejected-messages, restarts and safe-hold lines, each only when nonzero."""
    lines = []
    if (rej := summary.get("rejected_messages") or {}).get("total"):
        lines.append(
            f"rejected msgs     {rej['total']}: "
            + ", ".join(f"{r} {n}" for r, n in rej["by_reason"].items())
            + " (by process: "
            + ", ".join(f"{s} {p['total']}" for s, p in rej["by_process"].items())
            + ")"
        )
    if summary.get("restarts"):
        lines.append(
            "restarts          "
            + "; ".join(
                f"{r['role']} at step {r['step']} ({r['reason']})" for r in summary["restarts"]
            )
        )
    if summary.get("safe_hold_steps"):
        lines.append(
            "safe hold steps   "
            + ", ".join(f"{c} {n}" for c, n in summary["safe_hold_steps"].items())
        )
    return lines


def joined_text(summary: dict) -> str:
    """'at 3.6 s (within 2 cm from then on): RMS 0.0193 cm, max 0.0195 cm', or that the
    robot never joined the path."""
    bound = _fmt(summary.get("join_bound_m"), 100, " cm")
    if summary.get("joined_s") is None:
        return f"never (within {bound} to the end)"
    return (
        f"at {summary['joined_s']:.1f} s (within {bound} from then on): "
        f"RMS {_fmt(summary['joined_rms_position_error_m'], 100, ' cm')}, "
        f"max {_fmt(summary['joined_max_position_error_m'], 100, ' cm')}"
    )


def _tracking_lines(summary: dict) -> list[str]:
    """format_table's error table: against the path and the target, per window, the
    target's deviation from the path, and the estimation error."""
    tr, lines = summary.get("tracking") or {}, []
    if tr:
        j = summary.get("joined_s")
        head = "joined (-)" if j is None else f"joined (t >= {j:.1f} s)"
        lines.append(f"error (cm)        {'whole run':<24}{head:<24}last {LAST_WINDOW_S:g} s")
        names = {"path": "vs path", "target": "vs target", "target_vs_path": "target vs path"}
        for key, name in names.items():
            w = tr.get(key)
            if not w:
                continue
            cells = [
                f"RMS {_fmt(w['whole']['rms_m'], 100)} max {_fmt(w['whole']['max_m'], 100)}",
                f"RMS {_fmt(w['joined']['rms_m'], 100)} max {_fmt(w['joined']['max_m'], 100)}",
                f"mean {_fmt(w['last']['mean_m'], 100)}",
            ]
            lines.append(f"  {name:<16}{cells[0]:<24}{cells[1]:<24}{cells[2]}")
    est = summary.get("estimation") or {}
    if est.get("disturbance_rms") is not None:
        d = ", ".join(f"{v:.2g}" for v in est["disturbance_rms"])
        lines.append(
            f"estimation err    position RMS {_fmt(est['position_rms_m'], 100, ' cm')}, "
            f"disturbance RMS [{d}] N, N m (t >= {SETTLE_TIME_S:g} s)"
        )
    return lines


def _deliveries_line(summary: dict) -> list:
    d = summary.get("deliveries_per_step")
    if not d:
        return []
    top = sorted(d["by_kind"].items(), key=lambda kv: -kv[1])[:4]
    parts = ", ".join(f"{k} {v:.1f}" for k, v in top)
    return [f"bus deliveries    {d['total']:.1f} a step ({parts})"]


def _rounds_line(summary: dict) -> list:
    used = summary.get("rounds_used") or {}
    if len(used) <= 1 and not summary.get("rounds_disagree"):  # one count: nothing to say
        return [f"rounds a step     {next(iter(used))}"] if used and next(iter(used)) != "1" else []
    parts = ", ".join(f"{n}: {steps} steps" for n, steps in used.items())
    disagree = summary.get("rounds_disagree") or 0
    return [f"rounds a step     {parts}" + (f" ({disagree} steps disagreed)" if disagree else "")]


def _cost_line(summary: dict) -> list:
    n, of = summary.get("cost_rises"), summary.get("cost_steps")
    if not of:
        return []
    return [f"plant-wide cost   rose in {n} of {of} steps (from one round to the next)"]


def format_table(summary: dict) -> str:
    """A human-readable table of the summary."""
    f = _fmt
    lines = [
        f"controller        {summary['controller']}",
        f"steps             {summary['steps']}",
        f"position error    whole run: RMS {f(summary['rms_position_error_m'], 100, ' cm')}, "
        f"max {f(summary['max_position_error_m'], 100, ' cm')} (against the path)",
        f"joined the path   {joined_text(summary)}",
        *_tracking_lines(summary),
        f"step latency      p50 {f(summary['step_latency_ms']['p50'], 1, ' ms')}  "
        f"p99 {f(summary['step_latency_ms']['p99'], 1, ' ms')}  "
        f"max {f(summary['step_latency_ms']['max'], 1, ' ms')}",
        f"deadline misses   {summary['deadline_misses']}",
        *_rounds_line(summary),
        *_cost_line(summary),
        *_deliveries_line(summary),
        *_fault_lines(summary),
        "solve time        " + ("-" if not summary["solve_ms"] else ""),
    ]
    lines += [
        f"  {n:<15} p50 {f(s['p50'], 1, ' ms')}  p99 {f(s['p99'], 1, ' ms')}  "
        f"max {f(s['max'], 1, ' ms')}"
        for n, s in summary["solve_ms"].items()
    ]
    gaps = summary.get("unrecorded") or {}
    if gaps:  # (the bus dropped them: a wall-clock run under overload)
        text = ", ".join(f"{k} {len(v)} (first {v[0]})" for k, v in gaps.items())
        lines.append(f"not recorded      {text}")
    lines.append(f"recording         {summary['mcap']}")
    return "\n".join(lines)
