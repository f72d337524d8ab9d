"""The docs' benchmark tables, generated from the benchmarks' committed results files.

Each benchmark the docs quote writes, with its own command's ``--out DIR``, one results
file (``bench.record``: date, commit, machine, command, conditions, figures). Its
committed copy is ``docs/results/bench/NAME.json``; every block between
``<!-- bench:NAME:begin -->`` and ``<!-- bench:NAME:end -->`` in README.md and docs/ is
``render(NAME, ...)`` of those files, nothing else (``transformer-dmpc results
--update-docs --bench [NAME=FILE ...]``). A test checks that the blocks are what the
committed files give.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from analysis.results import ROOT, _table, block, generated_blocks, render_into
from bench.record import missing

#: where the committed results files of the benchmarks are
BENCH_DIR = ROOT / "docs" / "results" / "bench"
#: the files whose bench blocks come from them
DOC_FILES = ("README.md", "docs/results.md", "docs/speed.md", "docs/realtime.md",
             "docs/deployment.md", "docs/cli.md", "docs/architecture.md")  # fmt: skip
#: committed name -> the benchmark whose file it is
FILES = {
    "speed": "speed",
    "load": "load",
    "mission": "mission",
    "join": "join",
    "envelope": "envelope",
    "links": "links",
    "convergence": "convergence",
    "transfer": "transfer",
    "phases": "phases",
}
KIND = "bench"


def committed(root: Path = ROOT) -> dict[str, dict]:
    """name -> the committed results file of that name (those that exist)."""
    d = root / BENCH_DIR.relative_to(ROOT)
    return {
        n: json.loads((d / f"{n}.json").read_text()) for n in FILES if (d / f"{n}.json").exists()
    }


def check(name: str, record: dict) -> None:
    """A results file fit to be quoted as ``name``, else ValueError saying why."""
    if name not in FILES:
        raise ValueError(f"unknown bench file {name!r}; known: {', '.join(FILES)}")
    if not isinstance(record, dict):
        raise ValueError(f"{name}: not a benchmark's results file")
    lacks = missing(record)
    if lacks:
        raise ValueError(f"{name}: no {', '.join(lacks)} (not written by a bench's own command?)")
    if record["bench"] != FILES[name]:
        raise ValueError(f"{name}: a bench.{record['bench']} file, not bench.{FILES[name]}")
    if record.get("mode") == "quick":
        raise ValueError(f"{name}: a --quick or --smoke run: its figures are not quoted")


# -- the blocks --------------------------------------------------------------------------------


def _ms(v) -> str:
    return "-" if v is None else f"{v:.3g} ms"


def _machine(r: dict) -> str:
    """'2 cores; 1-min load 3.2 at the start' (the machine is shared: other work skews)."""
    ref = r["machine"].get("cpu_reference") or {}
    load = ref.get("load_1min")
    return f"{r['machine']['cores']} cores" + (
        "" if load is None else f"; 1-min load {load} at the start"
    )


def _source(name: str, r: dict) -> str:
    return (
        f"Generated from `docs/results/bench/{name}.json`: `{r['command']}`, "
        f"{r['date']}, commit `{r['commit']}`; {r['conditions']} ({_machine(r)})."
    )


def _own_table(name: str, r: dict) -> str:
    """The table the benchmark printed itself (its file's ``table``)."""
    return r["table"] + "\n\n" + _source(name, r)


def speed_headline(r: dict) -> str:
    f = r["figures"]
    return (
        f"The five agents' solves of one DMPC step take {_ms(f['dmpc_solves_p50_ms'])} in "
        f"all (p50, <= {f['rounds']} rounds), the centralised MPC ({f['cmpc_label']}) "
        f"{_ms(f['cmpc_p50_ms'])}: DMPC/CMPC {f['dmpc_over_cmpc']:.2g}, against the "
        f"paper's {f['paper_dmpc_over_cmpc']:.2g}. Across processes a step takes "
        f"{_ms(f['step_latency_p50_ms'])} p50, {_ms(f['step_latency_p99_ms'])} p99 with the "
        f"default rounds, {_ms(f['every_round_p50_ms'])} p50 with {f['rounds']} rounds every "
        f"step; its bare message pattern ({f['floor_case']}) {_ms(f['floor_p50_ms'])} p50."
    )


def speed_floor(r: dict) -> str:
    fl = r["results"]["floor"]
    cols = [
        ("pattern (no work)", lambda x: x["case"]),
        ("p50", lambda x: _ms(x["p50_ms"])),
        ("p99", lambda x: _ms(x["p99_ms"])),
        ("CPU a step, all processes", lambda x: _ms(x["cpu_total_ms_per_step"])),
    ]
    note = f"The agents spin {fl['solve_us']:.0f} µs a step in the rows with the solves' CPU."
    return _table(fl["rows"], cols) + "\n\n" + note + " " + _source("speed", r)


def links(r: dict) -> str:
    cols = [
        ("case", lambda kv: kv[0]),
        ("p50 ms", lambda kv: f"{kv[1]['p50_ms']:.2f}"),
        ("p99 ms", lambda kv: f"{kv[1]['p99_ms']:.2f}"),
        ("p50 / loopback TCP", lambda kv: f"{kv[1]['p50_ratio']:.2f}"),
        ("p99 / loopback TCP", lambda kv: f"{kv[1]['p99_ratio']:.2f}"),
        ("lost", lambda kv: str(kv[1]["lost"])),
    ]
    return _table(list(r["figures"].items()), cols) + "\n\n" + _source("links", r)


def join(r: dict) -> str:
    from bench.join import table as join_table

    return join_table(r["figures"]["rows"]) + "\n\n" + _source("join", r)


def envelope(r: dict) -> str:
    from bench.envelope import table as envelope_table

    return envelope_table(r["figures"]["rows"]) + "\n\n" + _source("envelope", r)


def convergence(r: dict) -> str:
    from bench.convergence import table as convergence_table

    return convergence_table(r["figures"]) + "\n\n" + _source("convergence", r)


def transfer(r: dict) -> str:
    from bench.transfer import table as transfer_table

    return transfer_table(r["figures"]["rows"]) + "\n\n" + _source("transfer", r)


def phases(r: dict) -> str:
    from bench.phases import table as phases_table

    return phases_table(r["figures"]["rows"]) + "\n\n" + _source("phases", r)


def mission(r: dict) -> str:
    f = r["figures"]
    written = "written" if f["summary_written"] else "NOT written"
    return (
        f"Every process ready {f['ready_s']:.1f} s after the launch, step 0 at "
        f"{f['step0_s']:.1f} s; {f['steps_done']} steps, then Ctrl-C: the summary "
        f"{written}; at most {f['max_rss_growth_mb']:.0f} MB more memory in any process "
        f"from its first sample to its last. " + _source("mission", r)
    )


def _load_case(r: dict, case: str) -> dict:
    c = (r["figures"] or {}).get(case)
    if c is None:
        raise ValueError(f"docs/results/bench/load.json has no case {case!r}")
    return c


def _kill(r: dict) -> str:
    c = _load_case(r, "kill")
    worst = f"{c['worst'][0]} {c['worst'][1]}" if c["worst"] else "none"
    back = ", ".join(c["restart_back"]) or "not restarted"
    return f"back in {back}; {c['misses']} deadline misses (most: {worst})"


def _flood(r: dict) -> str:
    c, off = _load_case(r, "flood"), _load_case(r, "flood, admission off")
    return f"{c['misses']} deadline misses; {off['misses']} with the admission checks off"


def _link(text: str, page: str) -> str:
    return f"{text} ([docs/{page}]({page}))"


#: the summary table's rows: what, the committed file, result(record)
SUMMARY = (
    ("computation of one step (Table 2)", "speed", lambda r: _link(
        f"DMPC: the five agents' solves {_ms(r['figures']['dmpc_solves_p50_ms'])} in all "
        f"(<= {r['figures']['rounds']} rounds), CMPC {_ms(r['figures']['cmpc_p50_ms'])} "
        f"p50: DMPC/CMPC {r['figures']['dmpc_over_cmpc']:.2g}, the paper's "
        f"{r['figures']['paper_dmpc_over_cmpc']:.2g}", "speed.md")),
    ("step latency across processes", "speed", lambda r: _link(
        f"{_ms(r['figures']['step_latency_p50_ms'])} p50 (default rounds), "
        f"{_ms(r['figures']['every_round_p50_ms'])} every round (`--round-tol 0`); its bare "
        f"message pattern {_ms(r['figures']['floor_p50_ms'])}", "speed.md")),
    ("a one-hour mission, its start and memory", "mission", lambda r: _link(
        f"ready in {r['figures']['ready_s']:.1f} s; at most "
        f"{r['figures']['max_rss_growth_mb']:.0f} MB more memory per process", "cli.md")),
    ("an agent SIGKILLed 10 s in, beside a CPU hog", "load", lambda r: _link(
        _kill(r), "realtime.md")),
    ("24 MB/s of hostile garbage, beside a CPU hog", "load", lambda r: _link(
        _flood(r), "realtime.md")),
    ("a round trip through the router: TLS, namespaces", "links", lambda r: _link(
        "p50 against loopback TCP: " + ", ".join(
            f"{k} {v['p50_ratio']:.2f}" for k, v in r["figures"].items()
            if k != "loopback tcp"), "deployment.md")),
)  # fmt: skip

#: the robustness study's row: its table is generated on its own page
ROBUSTNESS = (
    "| over random model errors up to ±30 % | `launch.py study --robustness`, 10 seeds a cell "
    "| every run counted, a roll-over worse than any tracked run "
    "| [docs/robustness.md](robustness.md) | see there | see there |"
)


def summary(records: dict) -> str:
    head = "| what | command | conditions | result | measured | commit |\n|---|---|---|---|---|---|"
    rows = [ROBUSTNESS]
    for what, name, result in SUMMARY:
        r = records.get(name)
        if r is None:
            raise ValueError(f"docs/results/bench/{name}.json is missing")
        conditions = f"{r['conditions']} ({_machine(r)})"
        cells = (what, f"`{r['command']}`", conditions, result(r), r["date"], f"`{r['commit']}`")
        rows.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    return "\n".join([head, *rows]) + "\n\nGenerated from `docs/results/bench/*.json`."


#: block name -> (the committed file it comes from, its text from that file)
BLOCKS = {
    "speed": ("speed", lambda r: _own_table("speed", r)),
    "speed_headline": ("speed", speed_headline),
    "speed_floor": ("speed", speed_floor),
    "load": ("load", lambda r: _own_table("load", r)),
    "mission": ("mission", mission),
    "join": ("join", join),
    "envelope": ("envelope", envelope),
    "links": ("links", links),
    "convergence": ("convergence", convergence),
    "transfer": ("transfer", transfer),
    "phases": ("phases", phases),
}


def render(name: str, records: dict) -> str:
    """The text of block ``name`` from the committed results files ``records``."""
    if name == "summary":
        return summary(records)
    if name not in BLOCKS:
        raise ValueError(f"no bench block {name!r}; blocks: summary, {', '.join(BLOCKS)}")
    source, fn = BLOCKS[name]
    if source not in records:
        raise ValueError(f"block {name!r}: docs/results/bench/{source}.json is missing")
    return fn(records[source])


def blocks(text: str) -> dict[str, str]:
    return generated_blocks(text, KIND)


def marker(name: str) -> tuple[str, str]:
    return block(name, KIND)


# -- the command's part -----------------------------------------------------------------------


def parse_files(specs: list[str]) -> dict[str, Path]:
    """``NAME=FILE`` or ``FILE`` (its name: the file's bench) -> name -> path."""
    out = {}
    for spec in specs:
        name, _, path = spec.rpartition("=")
        p = Path(path)
        try:
            record = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"--bench {spec}: {exc}") from None
        if not name and not (isinstance(record, dict) and record.get("bench")):
            raise ValueError(f"--bench {spec}: no bench field: not a benchmark's results file")
        name = name or record["bench"]
        check(name, record)
        out[name] = p
    return out


def update_docs(files: dict[str, Path] | None = None, root: Path = ROOT) -> list[Path]:
    """Copy ``files`` (name -> a bench's results file) into the committed ones, then rewrite
    every bench block of the tree from the committed files; the paths changed."""
    d = root / BENCH_DIR.relative_to(ROOT)
    changed = []
    for name, path in (files or {}).items():
        d.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, d / f"{name}.json")
        changed.append(d / f"{name}.json")
    records = committed(root)
    for rel in DOC_FILES:
        path = root / rel
        if not path.exists():
            continue
        text = path.read_text()
        new = render_into(text, lambda n: render(n, records), KIND)
        if new != text:
            path.write_text(new)
            changed.append(path)
    return changed
