"""``wmrf bench``: controllers x scenarios x seeds, resumable, on a process pool or Ray.

Output folder (``results/bench/<suite id>`` by default):

* ``cells/<controller>__<scenario>.json``: one finished cell each, written atomically as it
  arrives; a rerun skips every cell whose file has the same key (suite hash, scenario,
  controller fingerprint, seeds, length, package version) and retries cells that raised;
* ``results.json`` (everything: definitions, per-episode metrics, aggregates),
  ``episodes.csv``, ``summary.csv``, ``summary.md`` and ``summary.png``, rewritten at the end
  (each atomically: a temp file, then a rename).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

from wmrf_env import __version__
from wmrf_env._io import atomic_write_bytes, jsonable
from wmrf_env.bench import report
from wmrf_env.bench.backends import BACKENDS, Backend, run_local, run_ray
from wmrf_env.bench.controllers import DEFAULT_CONTROLLERS, ControllerSpec, resolve_controller
from wmrf_env.bench.runner import Cell, make_cell
from wmrf_env.bench.suites import DEFAULT_SUITE, Suite, get_suite, suite_hash, validate_seeds


class Progress:
    """Cells done / total with elapsed time and ETA.

    On a terminal, a ``tqdm`` bar (redrawn in place, last cell as postfix); otherwise (a log
    file, a pipe) one plain line per finished cell, so logs stay readable.
    """

    def __init__(self, total: int, skipped: int, stream=None) -> None:
        from tqdm import tqdm

        self.total, self.done = total, skipped
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.perf_counter()
        self.ran = 0
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        # smoothing=0: ETA from the average rate of the cells run now (skipped ones excluded)
        self.bar = tqdm(
            total=total,
            initial=skipped,
            file=self.stream,
            unit="cell",
            smoothing=0,
            dynamic_ncols=True,
            disable=not self.tty,
        )

    def update(self, res: dict) -> None:
        self.done += 1
        self.ran += 1
        fails = sum(bool(e["failed"]) for e in res["episodes"])
        tag = "error" if res["status"] == "error" else f"{fails} failed" if fails else "ok"
        last = f"{res['controller']} x {res['scenario']}: {res['wall_s']:.1f} s, {tag}"
        if self.tty:
            self.bar.set_postfix_str(last, refresh=False)
            self.bar.update(1)
            return
        el = time.perf_counter() - self.t0
        left = self.total - self.done
        eta = el / self.ran * left
        frac = self.done / max(self.total, 1)
        bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
        self.stream.write(
            f"[{bar}] {self.done}/{self.total} {100 * frac:3.0f}% "
            f"{_clock(el)} elapsed, ETA {_clock(eta)} | {last}\n"
        )
        self.stream.flush()

    def close(self) -> None:
        self.bar.close()


def _clock(s: float) -> str:
    s = int(round(s))
    return f"{s // 60:d}:{s % 60:02d}"


def atomic_write(path: Path, data: bytes | str) -> None:
    atomic_write_bytes(path, data.encode() if isinstance(data, str) else data)


def plan(
    suite_name: str = DEFAULT_SUITE,
    controllers=None,
    scenarios=None,
    seeds=None,
    seconds: float | None = None,
) -> tuple[Suite, list[ControllerSpec], list[Cell]]:
    """Resolve every name and build the cells; all bad input fails here, before any run."""
    suite = get_suite(suite_name)
    specs = [resolve_controller(c) for c in (controllers or DEFAULT_CONTROLLERS)]
    names = [s.name for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"controller names must be distinct, repeated: {dup} (use label=path)")
    scen = [suite.scenario(s) for s in scenarios] if scenarios else list(suite.scenarios)
    if seeds is not None:
        seeds = validate_seeds(seeds, "--seeds")
    if seconds is not None and not (isinstance(seconds, (int, float)) and 0 < seconds <= 3600):
        raise ValueError(f"--seconds must be in (0, 3600], got {seconds!r}")
    cells = [
        make_cell(
            suite,
            sc,
            spec,
            (sc.seeds[:1] if sc.deterministic else seeds) if seeds is not None else sc.seeds,
            seconds or sc.seconds,
        )
        for spec in specs
        for sc in scen
    ]
    return suite, specs, cells


def _earlier_cells(out: Path, suite: Suite, cells: list[Cell]) -> tuple[list[dict], dict]:
    """Cells of an earlier run in ``out`` that this run does not cover, to keep in its report.

    A frozen run with a subset of the controllers or scenarios never truncates the folder's
    report: the earlier frozen run's other cells stay in it when they are of the same suite
    (hash), package version, seeds and length, and their cell files are intact. Returns the
    cells and their controllers' specs (name -> spec).
    """
    f = out / "results.json"
    try:
        prev = json.loads(f.read_text()) if f.is_file() else None
    except (ValueError, UnicodeDecodeError):
        return [], {}
    if not (
        isinstance(prev, dict)
        and prev.get("suite_hash") == suite_hash(suite)
        and prev.get("package_version") == _version()
        and prev.get("frozen_seeds") is True
        and isinstance(prev.get("cells"), list)
    ):
        return [], {}
    pairs = {(c.controller.name, c.scenario) for c in cells}
    plan_of = {c.scenario: (list(c.seeds), c.seconds) for c in cells}
    specs = {s.get("name"): s for s in prev.get("controller_specs", []) if isinstance(s, dict)}
    kept: list[dict] = []
    for c in prev["cells"]:
        if not isinstance(c, dict) or (c.get("controller"), c.get("scenario")) in pairs:
            continue
        if c.get("controller") not in specs:
            continue
        sc = c.get("scenario")
        if sc in plan_of and plan_of[sc] != (c.get("seeds"), c.get("seconds")):
            continue  # the same scenario on other seeds or length: not comparable
        if sc not in plan_of and not any(s.name == sc for s in suite.scenarios):
            continue
        path = out / "cells" / f"{c['controller']}__{sc}.json"
        try:
            disk = json.loads(path.read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            continue
        if _intact(disk) and disk["key"] == c.get("key") and disk["status"] in ("ok", "error"):
            kept.append(disk)
    used = {c["controller"] for c in kept}
    return kept, {n: v for n, v in specs.items() if n in used}


def default_out(suite_id: str, seeds=None, seconds=None) -> Path:
    """The default output folder: ``results/bench/<suite>``.

    A run with other seeds or seconds (not citable) gets its own
    ``results/bench/<suite>_custom_<hash of seeds and seconds>``, never the suite's.
    """
    base = Path("results") / "bench"
    if seeds is None and seconds is None:
        return base / suite_id
    tag = json.dumps(
        {"seeds": None if seeds is None else [int(s) for s in seeds], "seconds": seconds}
    )
    return base / f"{suite_id}_custom_{hashlib.sha256(tag.encode()).hexdigest()[:8]}"


def _writable(folder: Path) -> None:
    """Create ``folder`` and check that files can be written there, before any cell runs."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".wmrf-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(
            f"--out {folder.parent}: cannot write cell files in {folder} ({exc.strerror or exc})"
        ) from None


def cell_digest(cell: dict) -> str:
    """sha256 of a cell's content (every entry but ``digest``), as written in its file."""
    body = {k: v for k, v in cell.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, indent=1, sort_keys=True).encode()).hexdigest()


def _intact(cell) -> bool:
    """A cell file's content is a cell this bench wrote: its schema and its digest."""
    if not isinstance(cell, dict) or not isinstance(cell.get("digest"), str):
        return False
    eps = cell.get("episodes")
    if not (
        isinstance(cell.get("key"), str)
        and cell.get("status") in ("ok", "error")
        and isinstance(eps, list)
        and all(isinstance(e, dict) for e in eps)
        and isinstance(cell.get("seeds"), list)
        and (cell["status"] != "ok" or len(eps) == len(cell["seeds"]))
    ):
        return False
    return cell_digest(cell) == cell["digest"]


def run_bench(
    suite: str = DEFAULT_SUITE,
    controllers=None,
    scenarios=None,
    seeds=None,
    seconds: float | None = None,
    out: str | Path | None = None,
    backend: Backend = "local",
    address: str | None = None,
    workers: int | None = None,
    plots: bool = True,
    progress: bool = True,
    command: str = "",
    stream=None,
) -> dict:
    """Run (or resume) a bench; returns the ``results.json`` content plus ``out`` (its folder).

    ``out`` defaults to :func:`default_out`; an unusable one fails before any cell runs.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    suite_obj, specs, cells = plan(suite, controllers, scenarios, seeds, seconds)
    t_start = time.perf_counter()
    out = Path(out or default_out(suite_obj.id, seeds, seconds))
    cell_dir = out / "cells"
    _writable(cell_dir)
    finished: dict[str, dict] = {}
    by_key = {c.key: c for c in cells}
    todo: list[Cell] = []
    damaged: list[str] = []
    for c in cells:
        f = cell_dir / c.file_name
        prev = None
        if f.is_file():
            try:
                prev = json.loads(f.read_text())
            except (ValueError, UnicodeDecodeError):
                prev = None
            if not _intact(prev):  # damaged, hand-edited or foreign: recomputed
                damaged.append(f.name)
                prev = None
        if prev and prev["key"] == c.key and prev["status"] == "ok":
            finished[c.key] = prev
        else:
            todo.append(c)
    nw = workers or os.cpu_count() or 1
    stream = stream if stream is not None else sys.stderr
    if progress:
        stream.write(
            f"wmrf bench {suite_obj.id}: {len(cells)} cells ({len(cells) - len(todo)} done "
            f"before, {len(todo)} to run) on {backend} with {nw} worker(s) -> {out}\n"
        )
    if damaged:  # said whether or not progress is shown: a cell file was not used
        stream.write(
            f"wmrf bench: recomputing {len(damaged)} cell file(s) that failed their check "
            f"(not a cell, or its content differs from its digest): {', '.join(damaged)}\n"
        )
    bar = Progress(len(cells), len(cells) - len(todo), stream) if progress else None

    def on_result(res: dict) -> None:
        res = {**res, "digest": cell_digest(res)}
        atomic_write(
            cell_dir / by_key[res["key"]].file_name,
            json.dumps(res, indent=1, sort_keys=True),
        )
        finished[res["key"]] = res
        if bar:
            bar.update(res)

    try:
        if todo:
            if backend == "ray":
                run_ray(todo, workers, on_result, address)
            else:
                run_local(todo, nw, on_result)
    finally:
        if bar:
            bar.close()
    ordered = [finished[c.key] for c in cells]
    frozen = seeds is None and seconds is None
    kept, kept_specs = _earlier_cells(out, suite_obj, cells) if frozen else ([], {})
    if kept:
        stream.write(
            f"wmrf bench: the report also keeps {len(kept)} cell(s) of an earlier run in {out} "
            "(same suite, seeds, length and version; not rerun)\n"
        )
        ordered += kept
    rows, warnings = report.aggregates(ordered, suite_obj)
    errors = [
        f"{c['controller']} on {c['scenario']}: {c['error'].splitlines()[0]}"
        for c in ordered
        if c["status"] == "error"
    ]
    names = {s.name for s in specs}
    result = {
        "suite": suite_obj.id,
        "suite_hash": suite_hash(suite_obj),
        "package_version": _version(),
        "command": command or "wmrf bench",
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "run_wall_s": time.perf_counter() - t_start,
        "cells_wall_s": float(sum(c["wall_s"] for c in ordered)),
        "backend": backend,
        "frozen_seeds": frozen,
        "controllers": [s.name for s in specs] + [n for n in kept_specs if n not in names],
        "controller_specs": [asdict(s) for s in specs]
        + [v for n, v in kept_specs.items() if n not in names],
        "scenarios": list(
            dict.fromkeys([c.scenario for c in cells] + [c["scenario"] for c in kept])
        ),
        "scenario_defs": [asdict(s) for s in suite_obj.scenarios],
        "warnings": warnings + [f"cell raised: {e}" for e in errors],
        "aggregates": rows,
        "cells": ordered,
    }
    result = jsonable(result)
    atomic_write(
        out / "results.json", json.dumps(result, indent=1, sort_keys=True, allow_nan=False)
    )
    atomic_write(out / "episodes.csv", report.episodes_csv(ordered))
    atomic_write(out / "summary.csv", report.summary_csv(rows))
    atomic_write(out / "summary.md", report.markdown(result))
    if plots:
        png = report.plot(result)
        if png is not None:
            atomic_write(out / "summary.png", png)
        elif progress:
            stream.write("no summary.png: matplotlib is missing (pip install 'wmrf-env[plot]')\n")
    return {**result, "out": str(out)}


def _version() -> str:
    return __version__
