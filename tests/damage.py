"""The damage fuzzer: random damage to a complete cache, then ``verify`` and the same runs again.

For every draw exactly one of two things must hold: the runs' results (their reports, every
store's arrays, every cached figure) are bit-identical to the clean runs', or a run refuses
with one line naming the damaged store and the run after it is bit-identical (never
different results, never a second run that fails the same way). ``verify`` must find the
damage (exit 1) and, after the runs, find none (exit 0).

Run it long: ``python -m tests.damage --draws 200 --seed 1`` (prints a table: draws of each
kind, what verify found, how the runs answered). The short version is in CI
(``tests/test_damage_fuzzer.py``), a long one under ``-m soak``.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import io
import json
import logging
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zarr

KINDS = ("delete", "truncate", "zero", "bit_flip", "swap_chunks", "copy_chunk", "metadata",
         "attribute", "copy_store")

#: the runs of the fuzzed cache: every kind of store (dense and refined transition, viable,
#: robust, margin, bifurcation, stochastic with its chain, figures)
BASE = ("model=slip", "grid=24", "transition.chunk_points=200", "robust.eta_deg=[2.5,5]",
        "progress=false", "cluster.processes=false")
RUNS: dict[str, tuple[str, ...]] = {
    "dense": (*BASE, "stochastic.enabled=true", "stochastic.levels=[2.5,5]"),
    "refined": (*BASE, "transition.refine=4", "bifurcation.enabled=false"),
}
#: the optimization's checkpoints too (slower: the long version only)
OPTIMIZE = ("+experiment=optimize", "grid=6", "pso.grid=6", "pso.particles=4", "pso.max_iter=3",
            "pso.tol=0", "resolution.grids=[]", "operating_point.samples=3",
            "operating_point.inset_points=5", "pso.linear_kv=[8000,32000]", "progress=false",
            "cluster.processes=false")

#: report entries that describe how a run went, not what it found
VOLATILE = {"stages", "status", "timings_s", "driver_peak_rss_MB", "stores", "run_dir",
            "seconds"}


@dataclass(frozen=True)
class Damage:
    kind: str
    target: str  #: the damaged file or store, relative to the cache root
    detail: str = ""


@dataclass(frozen=True)
class Finding:
    damage: Damage
    verify_found: bool
    answer: str  #: "identical", "refused, then identical", or what went wrong
    refusal: str = ""
    killed: str = ""  #: the transition store left as a killed run leaves it, if any

    @property
    def ok(self) -> bool:
        # a deleted checkpoint leaves no trace to find: it is an optimization not yet run
        # a killed store's former manifest is not read (it is bound anew when completed), and
        # its deleted flag is a kill between a chunk's data and its flag: redone, no damage
        killed = f"{self.killed}/" if self.killed else "//"
        traceless = (self.damage.kind == "delete" and self.damage.target.startswith("pso/")) \
            or self.damage.target == f"{killed}manifest.json" or (
                self.damage.kind == "delete"
                and self.damage.target.startswith(f"{killed}_progress/chunk_complete/c/"))
        return (self.verify_found or traceless) and self.answer in (
            "identical", "refused, then identical")


# --------------------------------------------------------------------------------------------
# the damage


def _files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file() and ".locks" not in p.parts
                  and not p.name.endswith(".partial"))


def _chunks(root: Path) -> dict[tuple[Path, str], list[Path]]:
    """Chunk files by (store, array)."""
    out: dict[tuple[Path, str], list[Path]] = collections.defaultdict(list)
    for store in sorted(root.glob("*/*.zarr")):
        for p in sorted(store.rglob("*")):
            rel = p.relative_to(store).parts
            if p.is_file() and "c" in rel:
                out[(store, "/".join(rel[:rel.index("c")]))].append(p)
    return out


def _edit_value(rng: np.random.Generator, value: Any) -> Any:
    if isinstance(value, bool):
        return not value
    if isinstance(value, int | float):
        return value + (1 if isinstance(value, int) else 0.5)
    if isinstance(value, str):
        return value + "x"
    if isinstance(value, list):
        return value[:-1] if value else [0]
    if isinstance(value, dict):
        return {**value, "edited": True}
    return "edited"


def _damage(kind: str, rng: np.random.Generator, root: Path, within: Path | None = None
            ) -> Damage | None:
    files = _files(within or root)
    pick = files[rng.integers(len(files))]
    rel = str(pick.relative_to(root))
    if kind == "delete":
        pick.unlink()
        return Damage(kind, rel)
    if kind == "truncate":
        data = pick.read_bytes()
        n = int(rng.integers(len(data))) if data else 0
        pick.write_bytes(data[:n])
        return Damage(kind, rel, f"{len(data)} -> {n} bytes")
    if kind == "zero":
        pick.write_bytes(bytes(pick.stat().st_size))
        return Damage(kind, rel)
    if kind == "bit_flip":
        data = bytearray(pick.read_bytes())
        if not data:
            return None
        at = int(rng.integers(len(data)))
        data[at] ^= 1 << int(rng.integers(8))
        pick.write_bytes(bytes(data))
        return Damage(kind, rel, f"byte {at}")
    chunks = {k: v for k, v in _chunks(root).items() if within is None or k[0] == within}
    if kind == "swap_chunks":
        groups = [(k, v) for k, v in chunks.items()
                  if len({p.read_bytes() for p in v}) > 1]
        if not groups:
            return None
        (store, array), paths = groups[rng.integers(len(groups))]
        a, b = rng.choice(len(paths), 2, replace=False)
        while paths[a].read_bytes() == paths[b].read_bytes():
            a, b = rng.choice(len(paths), 2, replace=False)
        pa, pb = paths[a], paths[b]
        da, db = pa.read_bytes(), pb.read_bytes()
        pa.write_bytes(db)
        pb.write_bytes(da)
        return Damage(kind, str(pa.relative_to(root)), f"with {pb.relative_to(store)}")
    if kind == "copy_chunk":
        keys = list(chunks)
        if not keys:
            return None
        dst_key = keys[rng.integers(len(keys))]
        others = [k for k in _chunks(root) if k != dst_key]
        src_key = others[rng.integers(len(others))]
        dst = chunks[dst_key][rng.integers(len(chunks[dst_key]))]
        src = chunks[src_key][rng.integers(len(chunks[src_key]))]
        if src.read_bytes() == dst.read_bytes():
            return None
        shutil.copyfile(src, dst)
        return Damage(kind, str(dst.relative_to(root)), f"from {src.relative_to(root)}")
    if kind == "metadata":
        metas = [p for p in files if p.name == "zarr.json"]
        meta = metas[rng.integers(len(metas))]
        text = meta.read_text()
        if rng.random() < 0.5:
            n = int(rng.integers(len(text)))
            meta.write_text(text[:n])
            return Damage(kind, str(meta.relative_to(root)), f"truncated to {n} chars")
        doc = json.loads(text)
        field = [k for k in ("shape", "fill_value", "dimension_names", "chunk_grid",
                             "data_type") if k in doc]
        if not field:
            return None
        name = field[rng.integers(len(field))]
        doc[name] = _edit_value(rng, doc[name])
        meta.write_text(json.dumps(doc))
        return Damage(kind, str(meta.relative_to(root)), f"{name} edited")
    if kind == "attribute":
        metas = [p for p in files if p.name == "zarr.json"
                 and json.loads(p.read_text()).get("attributes")]
        meta = metas[rng.integers(len(metas))]
        doc = json.loads(meta.read_text())
        name = sorted(doc["attributes"])[rng.integers(len(doc["attributes"]))]
        new = _edit_value(rng, doc["attributes"][name])
        doc["attributes"][name] = new
        meta.write_text(json.dumps(doc))
        store = next(p for p in meta.parents if p.suffix == ".zarr")
        member = str(meta.parent.relative_to(store))
        if member != "." and rng.random() < 0.5:  # the root's consolidated copy as well
            root_meta = store / "zarr.json"
            rdoc = json.loads(root_meta.read_text())
            node = rdoc.get("consolidated_metadata", {}).get("metadata", {}).get(member)
            if node is not None:
                node.setdefault("attributes", {})[name] = new
                root_meta.write_text(json.dumps(rdoc))
        return Damage(kind, str(meta.relative_to(root)), f"{name} edited")
    if kind == "copy_store":
        stages = [d for d in sorted(root.iterdir()) if len(list(d.glob("*.zarr"))) > 1]
        stage = within.parent if within else stages[rng.integers(len(stages))]
        stores = sorted(stage.glob("*.zarr"))
        a, b = rng.choice(len(stores), 2, replace=False)
        if within:  # another store over this one
            b = stores.index(within)
            a = (b + 1 + int(rng.integers(len(stores) - 1))) % len(stores)
        shutil.rmtree(stores[b])
        shutil.copytree(stores[a], stores[b])
        return Damage(kind, str(stores[b].relative_to(root)), f"from {stores[a].name}")
    raise ValueError(kind)


def kill(seed: int, root: Path) -> str:
    """Leave one transition store as a run killed while filling (or repairing) it leaves it:
    not complete, a random half of its chunks unflagged and their files deleted, its former
    manifest kept or gone; returns its path (relative to ``root``)."""
    rng = np.random.default_rng(seed)
    stores = sorted(root.glob("transition/*.zarr"))
    store = stores[rng.integers(len(stores))]
    group = zarr.open_group(str(store), mode="r+")
    group.attrs["complete"] = False
    if rng.random() < 0.5:
        (store / "manifest.json").unlink()
    flags = group["_progress/chunk_complete"]
    chunks = list(np.ndindex(flags.shape))
    for i in rng.choice(len(chunks), len(chunks) // 2, replace=False):
        index = chunks[i]
        flags[index] = 0
        for path in store.glob("*/c"):  # the chunk's files of every array over the grid
            p = path.joinpath(*map(str, index))
            if p.is_dir():
                shutil.rmtree(p)
            elif p.is_file() and len(index) > 1:  # (not a 1-D coordinate's chunk)
                p.unlink()
    return str(store.relative_to(root))


def damage(kind: str, seed: int, root: Path, within: str = "") -> Damage:
    """Apply one draw of ``kind`` to the cache at ``root`` (to its store ``within``, if given:
    a copy_store then copies another store over it)."""
    rng = np.random.default_rng(seed)
    for attempt in range(100):  # (within a store without a target: anywhere)
        where = root / within if within and attempt < 50 else None
        found = _damage(kind, rng, root, where)
        if found is not None:
            return found
    raise RuntimeError(f"no target for {kind} in {root}")


# --------------------------------------------------------------------------------------------
# the runs and their results


def _compose(overrides: tuple[str, ...], root: Path) -> Any:
    from hydra import compose, initialize_config_dir

    from pipeline.config.config_dir import config_dir
    from pipeline.config.schema import register

    register()
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        return compose(config_name="config", overrides=[*overrides, f"store.root={root}"])


def _plain(value: Any, root: str, out: str) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v, root, out) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [_plain(v, root, out) for v in value]
    if isinstance(value, str):
        return value.replace(root, "<root>").replace(out, "<out>")
    return value


def run_once(overrides: tuple[str, ...], root: Path, out: Path) -> dict[str, Any]:
    """One run's results: its report without what describes how the run went."""
    from pipeline.run import run

    return _plain(json.loads(json.dumps(run(_compose(overrides, root), out_dir=out),
                                        default=str)), str(root), str(out))


def contents(root: Path) -> tuple[dict[str, Any], set[str]]:
    """Every usable store's arrays (bytes) and every whole cached file (figures,
    checkpoints) by path; and the stores and files that are damaged (no run needed them)."""
    from pipeline.experiments.optimize import checkpoint_damage
    from pipeline.stores import cache, files

    out: dict[str, Any] = {}
    damaged: set[str] = set()
    for store in sorted(root.glob("*/*.zarr")):
        rel = str(store.relative_to(root))
        if cache.unusable(str(store)) is not None:
            damaged.add(rel)
            continue
        group = zarr.open_group(str(store), mode="r")
        for name, arr in sorted(group.members(max_depth=None)):
            if isinstance(arr, zarr.Array):
                out[f"{rel}/{name}"] = arr[...].tobytes()
    for p in [*root.glob("figures/*"), *root.glob("pso/*.json")]:
        if p.name.endswith((".sha256", ".partial")):
            continue
        why = checkpoint_damage(str(p)) if p.parent.name == "pso" else files.file_damage(str(p))
        if why is None:
            out[str(p.relative_to(root))] = p.read_bytes()
        else:
            damaged.add(str(p.relative_to(root)))
    return out, damaged


def verify(root: Path) -> tuple[int, str]:
    from pipeline.__main__ import verify as verify_command

    text = io.StringIO()
    with contextlib.redirect_stdout(text), contextlib.redirect_stderr(text):
        code = verify_command([f"store.root={root}"])
    return code, text.getvalue()


@dataclass
class CleanCache:
    """The clean runs: their cache and results."""

    root: Path
    results: dict[str, dict[str, Any]]
    contents: dict[str, Any]
    runs: dict[str, tuple[str, ...]]


def build(where: Path, runs: dict[str, tuple[str, ...]]) -> CleanCache:
    root = where / "cache"
    results = {name: run_once(args, root, where / "runs" / name) for name, args in runs.items()}
    found, left = contents(root)
    assert not left, left
    return CleanCache(root, results, found, runs)


def _differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    return sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))


def draw(clean: CleanCache, kind: str, seed: int, work: Path, killed: bool = False
         ) -> Finding:
    """Copy the clean cache (``killed``: with a transition store as a killed run leaves
    it), damage it, verify, run every run again (twice if one refuses)."""
    root = work / "cache"
    shutil.copytree(clean.root, root)
    victim = kill(seed, root) if killed else ""
    inside = killed and seed % 2 == 0  # half of the killed draws damage the killed store
    hurt = damage(kind, seed, root, victim if inside else "")
    found = _draw(clean, hurt, root, work)
    return dataclasses.replace(found, killed=victim)


def _draw(clean: CleanCache, hurt: Damage, root: Path, work: Path) -> Finding:
    code, _ = verify(root)
    refusal = ""
    for name, args in clean.runs.items():
        try:
            got = run_once(args, root, work / name)
        except Exception as exc:  # a refusal: one line naming the damaged store
            refusal = str(exc)
            if "\n" in refusal.strip() or str(root) not in refusal:
                return Finding(hurt, code == 1, f"failed without naming a store: "
                               f"{type(exc).__name__}: {refusal[:300]}", refusal)
            try:
                got = run_once(args, root, work / f"{name}-again")
            except Exception as again:
                return Finding(hurt, code == 1, f"failed twice: {type(again).__name__}: "
                               f"{str(again)[:300]}", refusal)
        if got != clean.results[name]:
            diff = _differences(got, clean.results[name])
            return Finding(hurt, code == 1, f"different results in {name}: {diff}", refusal)
    # every store and file either as clean, or damaged (no run needed it: an evaluation's
    # store behind a complete swarm checkpoint) and named by verify; never usable and other
    found, left = contents(root)
    diff = [k for k in _differences(found, clean.contents)
            if k in found or not any(k.startswith(d) for d in left)]
    if diff:
        return Finding(hurt, code == 1, f"different contents: {diff[:5]}", refusal)
    after, text = verify(root)
    unnamed = [d for d in left if d not in text]  # (a killed store left: "incomplete")
    if unnamed or (after != 0 and not left):
        return Finding(hurt, code == 1, f"verify after the runs: {text[-500:]}", refusal)
    return Finding(hurt, code == 1, "refused, then identical" if refusal else "identical",
                   refusal)


def draws(n: int, seed: int) -> list[tuple[str, int, bool]]:
    """Draw i: kind i mod 9 (every kind as often as the others), its own seed, and every
    second round of the kinds with a transition store killed first (every kind both ways)."""
    return [(KINDS[i % len(KINDS)], seed * 100_003 + i, (i // len(KINDS)) % 2 == 1)
            for i in range(n)]


def table(findings: list[Finding]) -> str:
    """Draws of each kind, what verify found, how the runs answered."""
    rows = ["kind         draws  killed first  verify found  identical  refused+identical  "
            "wrong"]
    for kind in KINDS:
        got = [f for f in findings if f.damage.kind == kind]
        if not got:
            continue
        rows.append(f"{kind:<12} {len(got):>5}  {sum(bool(f.killed) for f in got):>12}  "
                    f"{sum(f.verify_found for f in got):>12}  "
                    f"{sum(f.answer == 'identical' for f in got):>9}  "
                    f"{sum(f.answer == 'refused, then identical' for f in got):>17}  "
                    f"{sum(not f.ok for f in got):>5}")
    return "\n".join(rows)


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """The runs' logs above warnings only (a draw's repair warns by design)."""
    logger = logging.getLogger()
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def main(argv: list[str] | None = None, report: Callable[[str], None] = print) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=90)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--verbose", action="store_true", help="one line per draw")
    parser.add_argument("--optimize", action="store_true",
                        help="fuzz the optimization's checkpoints too (slower)")
    args = parser.parse_args(argv)
    runs = {**RUNS, **({"optimize": OPTIMIZE} if args.optimize else {})}
    findings = []
    with tempfile.TemporaryDirectory() as tmp, quiet():
        clean = build(Path(tmp) / "clean", runs)
        for i, (kind, seed, killed) in enumerate(draws(args.draws, args.seed)):
            found = draw(clean, kind, seed, Path(tmp) / f"draw{i}", killed)
            shutil.rmtree(Path(tmp) / f"draw{i}")
            findings.append(found)
            if args.verbose and found.ok:
                report(f"ok    {found.damage}: {found.answer}")
            if not found.ok:
                report(f"WRONG {found.damage}: verify found={found.verify_found}, "
                       f"{found.answer}")
    report(table(findings))
    return 0 if all(f.ok for f in findings) else 1


if __name__ == "__main__":
    sys.exit(main())
