"""Fingerprint a set of small runs, to show that a refactor changed no result.

``python benchmarks/fingerprint.py record OUT.json [--work DIR]`` runs every configuration of
:data:`RUNS` (``python -m pipeline``, one shared store root) and writes, per store, the
SHA-256 of every array's decoded values (dtype, shape and bytes; not the compressed files)
and of its attributes that describe content (not the recorded config, package versions,
upstream URLs or timings), and per run the report's numbers (timings, paths and the run's
own stages' statuses left out). ``python benchmarks/fingerprint.py compare A.json B.json``
prints every difference: stores present in one only (by stage and key), arrays whose values
differ, and report entries that differ. Exit status 1 if anything differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import zarr

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "damped_slip"

#: label -> the command line's arguments (small grids: the whole set runs in a few minutes)
RUNS: dict[str, list[str]] = {
    "slip": ["model=slip", "grid=41", "robust.eta_deg=[0,2.5,5,10]"],
    "nslip_stochastic": ["model=nslip", "grid=41", "stochastic.enabled=true",
                         "robust.eta_deg=[2.5,5]", "stochastic.levels=[2.5,5]"],
    "nslip_refined": ["model=nslip", "grid=65", "transition.refine=8",
                      "transition.chunk_points=1000", "robust.eta_deg=[2.5,5]"],
    "monoped": ["model=monoped", "grid=5"],
    "paper": ["+experiment=paper", "grid=31", "sweep.energies_J=[1500,1860]",
              "stochastic.enabled=true", "stochastic.levels=[2.5]"],
    "monoped_paper": ["+experiment=monoped_paper", "grid=5", "resolution.grids=[4,5]"],
    "optimize": ["+experiment=optimize", "pso.grid=4", "pso.particles=3", "pso.max_iter=2",
                 "grid=5", "resolution.grids=[4]"],
    "own_model": ["model=damped_slip", "grid=8", f"hydra.searchpath=[file://{EXAMPLE}]"],
}

#: attributes that record provenance or time, not content
VOLATILE_ATTRS = {"config", "versions", "upstream", "seconds", "content"}
#: report entries that are not results
VOLATILE_REPORT = {"timings_s", "driver_peak_rss_MB", "stages", "stores", "store", "status",
                   "seconds", "files", "figure", "wall_s", "evaluations_per_minute",
                   "checkpoint"}


def _digest(values: np.ndarray) -> str:
    h = hashlib.sha256(f"{values.dtype.str}{values.shape}".encode())
    if values.dtype == object:
        h.update(json.dumps(values.tolist()).encode())
    else:
        h.update(np.ascontiguousarray(values).tobytes())
    return h.hexdigest()[:16]


def _content_attrs(attrs: dict[str, Any]) -> Any:
    def strip(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if k not in VOLATILE_ATTRS}
        return v
    return strip(dict(attrs))


def store_fingerprint(url: Path) -> dict[str, Any]:
    group = zarr.open_group(str(url), mode="r")
    arrays = {name: _digest(arr[...]) for name, arr in group.members(max_depth=None)
              if isinstance(arr, zarr.Array)}
    return {"arrays": arrays, "attrs": hashlib.sha256(json.dumps(
        _content_attrs(group.attrs.asdict()), sort_keys=True, default=str).encode()
        ).hexdigest()[:16]}


def _report(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _report(v) for k, v in value.items() if k not in VOLATILE_REPORT}
    if isinstance(value, list):
        return [_report(v) for v in value]
    if isinstance(value, str) and ("/" in value and (".zarr" in value or ".png" in value)):
        return "<path>"
    return value


def record(out: Path, work: Path) -> None:
    root = work / "cache"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(EXAMPLE)]),
           "CI": "true"}
    reports = {}
    for label, args in RUNS.items():
        run_dir = work / "runs" / label
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "pipeline", *args, f"store.root={root}",
                        f"hydra.run.dir={run_dir}", "progress=false"], cwd=work, env=env,
                       check=True, stdout=subprocess.DEVNULL)
        print(f"{label}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        reports[label] = _report(json.loads((run_dir / "report.json").read_text()))
    stores = {}
    for url in sorted(root.glob("*/*.zarr")):
        stores[f"{url.parent.name}/{url.name}"] = store_fingerprint(url)
    out.write_text(json.dumps({"stores": stores, "reports": reports}, indent=1,
                              sort_keys=True))
    print(f"{len(stores)} stores, {len(reports)} runs -> {out}", file=sys.stderr)


def compare(a_path: Path, b_path: Path) -> int:
    a, b = json.loads(a_path.read_text()), json.loads(b_path.read_text())
    differ = 0
    only_a = sorted(set(a["stores"]) - set(b["stores"]))
    only_b = sorted(set(b["stores"]) - set(a["stores"]))
    for name in only_a:
        print(f"store only in {a_path.name}: {name}")
    for name in only_b:
        print(f"store only in {b_path.name}: {name}")
    differ += len(only_a) + len(only_b)
    same = 0
    for name in sorted(set(a["stores"]) & set(b["stores"])):
        sa, sb = a["stores"][name], b["stores"][name]
        for arr in sorted(set(sa["arrays"]) | set(sb["arrays"])):
            if sa["arrays"].get(arr) != sb["arrays"].get(arr):
                print(f"array differs: {name}/{arr}")
                differ += 1
            else:
                same += 1
        if sa["attrs"] != sb["attrs"]:
            print(f"content attributes differ: {name}")
            differ += 1
    # stores by stage and the digests of their arrays, whatever their key: a store whose key
    # changed but whose arrays did not
    by_content_a = {json.dumps(v["arrays"], sort_keys=True): k for k, v in a["stores"].items()}
    for name in only_b:
        match = by_content_a.get(json.dumps(b["stores"][name]["arrays"], sort_keys=True))
        if match:
            print(f"  {name}: the same arrays as {match} (its key changed)")
    for label in sorted(set(a["reports"]) | set(b["reports"])):
        for path, va, vb in _diff(a["reports"].get(label), b["reports"].get(label), label):
            print(f"report differs: {path}: {json.dumps(va)[:120]} -> {json.dumps(vb)[:120]}")
            differ += 1
    print(f"{same} arrays identical, {differ} differences")
    return 1 if differ else 0


def _diff(a: Any, b: Any, path: str) -> list[tuple[str, Any, Any]]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            out += _diff(a.get(k), b.get(k), f"{path}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        out = []
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            out += _diff(x, y, f"{path}[{i}]")
        return out
    return [] if a == b else [(path, a, b)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("out", type=Path)
    rec.add_argument("--work", type=Path, default=None, help="kept if given")
    rec.add_argument("--only", nargs="*", default=None, help="labels of RUNS to run")
    cmp_ = sub.add_parser("compare")
    cmp_.add_argument("a", type=Path)
    cmp_.add_argument("b", type=Path)
    args = parser.parse_args()
    if args.command == "compare":
        return compare(args.a, args.b)
    if args.only:
        for label in set(RUNS) - set(args.only):
            del RUNS[label]
    work = args.work or Path(tempfile.mkdtemp(prefix="fingerprint-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        record(args.out.resolve(), work)
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
