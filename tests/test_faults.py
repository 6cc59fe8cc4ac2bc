"""Fault tolerance: a run SIGKILLed at random moments, ten times in a row, and two runs of
one config on one cache at once; both end with an uninterrupted run's stores, bit for bit.

Concurrent runs, the design: a per-store lock plus idempotent chunk writes.
``locks.store_lock`` is an ``flock`` on ``<root>/.locks/<stage>-<store>.lock`` (outside the
store, so replacing the store keeps it; the kernel drops it when its holder dies, so a
killed run leaves no stale lock). Every write of a store's root ``zarr.json`` is under it:

* ``plan_transition_stores`` (reuse / resume / start over, create the template). Unlocked,
  the second run found the first one's template half-built (no ``template_complete``), took
  it for a killed run's and removed it ("starting over") under the first run -- seen here
  as ``OSError: Directory not empty`` or ``KeyError: 'next_state'`` in 3 tries of 3. Locked,
  it plans once the template is complete and resumes it.
* Both runs then compute the missing chunks: identical bytes, each chunk file replaced
  atomically by zarr (temporary file, rename), data before flag; a reader sees one whole
  copy of the same bytes, never a partial chunk.
* ``mark_complete`` (consolidate, then ``complete: true``) leaves a complete store alone.
  Unlocked, B's ``consolidate_metadata`` could read ``zarr.json`` (``complete: false``)
  before A flagged it and write it back after: the store looked incomplete again until B's
  own flag (A, loading the store next with ``require_complete``, could fail; B killed in
  between left it incomplete until the next run, which finds every chunk flag set and only
  completes it). Never the other way round: ``complete: true`` is written only once every
  flag is set and the metadata are consolidated, so no interleaving lets a reader take an
  incomplete transition store for complete, or corrupts it.
* Derived stores (viable, robust, threshold): ``write_arrays`` = ``create_group(replace=
  True)`` + arrays + complete. Unlocked, two runs writing one store interleaved: B's replace
  removed A's arrays mid-write (A failed: ``FileNotFoundError``, ``Directory not empty``),
  and A could flag B's half-written store complete -- its missing chunks read back as fill
  values and pass ``verify_group``: a wrong store taken for complete, for good had B been
  killed then. Locked, a writer that had to wait keeps the store the other run has just
  completed (same key, same content) instead of removing it from under that run, which may
  be reading it.
* A complete store is never removed in place (``force=true``, or damage found): the
  replacement is written beside it (``<store>.staging-<pid>-<id>``, marked in use by an
  ``flock`` of its own) and swapped in whole by one ``renameat2(RENAME_EXCHANGE)``, so a run
  reading the store meanwhile reads the old copy or the new one, never a gap (the same
  bytes: the key is the content). A killed run's staging copy (its lock free) is removed by
  the next run of that store.
* Roots not on the local file system (s3://, memory://) get no lock: the old behaviour.
* Not covered by the lock: the figure cache (``figure_cache.cached_figure``) writes every
  run's copy to the same ``<figure>.partial`` and then moves it; two runs drawing one figure
  at once can truncate each other's copy or fail the second move (FileNotFoundError). Not
  seen in these tests; fix there with a unique temporary name.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zarr

from pipeline.stages.transition.store import PROGRESS, corrupt_chunks
from pipeline.stores import cache, files, locks
from tests.conftest import ROOT, run_cli

# ~10-20 s uninterrupted on 2 busy cores: startup, 64 chunks, 8 derived stores, 5 figures
ARGS = ["model=nslip", "grid=80", "transition.chunk_points=100", "robust.eta_deg=[2.5,5]",
        "cluster.n_workers=1", "figures.dpi=40"]
TIMEOUT_S = 240


def _start(root: Path, run_dir: Path, *extra: str) -> tuple[subprocess.Popen, Path]:
    """``python -m pipeline`` in its own process group (the driver and its Dask workers)."""
    log = run_dir.with_suffix(".log")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CI": "true"}
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "pipeline", *ARGS, *extra, f"store.root={root}",
             f"hydra.run.dir={run_dir}"], cwd=run_dir.parent, env=env,
            start_new_session=True, stdout=out, stderr=subprocess.STDOUT)
    return proc, log


def _finish(proc: subprocess.Popen, log: Path) -> str:
    proc.wait(timeout=TIMEOUT_S)
    text = log.read_text()
    assert proc.returncode == 0, text[-4000:]
    return text


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the whole process group, then wait until none of it is left (no straggling
    worker may write into the store while it is inspected)."""
    with contextlib.suppress(ProcessLookupError):  # already gone
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 30
    while True:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        assert time.monotonic() < deadline, "processes of the killed run are still alive"
        time.sleep(0.05)


def _stores(root: Path) -> dict[str, Path]:
    """Store directories by path relative to the root (zarr.json or not: debris too)."""
    return {p.relative_to(root).as_posix(): p for p in sorted(root.glob("*/*.zarr"))}


def _raw_attrs(store: Path) -> dict | None:
    """The root zarr.json's attributes as on disk (None: no zarr.json). Written atomically by
    zarr (a temporary file, then a rename), so always whole."""
    meta = store / "zarr.json"
    return json.loads(meta.read_text())["attributes"] if meta.exists() else None


def _normalized(value, root: Path) -> str:
    """Attributes (or report entries) as JSON, with the store root (in the config and the
    upstream URLs) masked."""
    plain = dict(value) if hasattr(value, "keys") else value
    return json.dumps(plain, sort_keys=True, default=str).replace(str(root), "<root>")


def _provenance_masked(attrs) -> dict:
    """A store's attributes without ``config.force`` of the run that wrote it (provenance: a
    force=true run's store records it, the content is the same)."""
    out = dict(attrs)
    if isinstance(out.get("config"), dict):
        out["config"] = {k: v for k, v in out["config"].items() if k != "force"}
    return out


def _assert_same_store(got: Path, got_root: Path, want: Path, want_root: Path) -> None:
    """Same arrays (names, dtypes, shapes, every bit: NaN payloads and signed zeros too),
    same array and group attributes up to the store root."""
    a, b = zarr.open_group(str(got), mode="r"), zarr.open_group(str(want), mode="r")
    assert _normalized(_provenance_masked(a.attrs), got_root) == _normalized(
        _provenance_masked(b.attrs), want_root), got
    names = [n for n, _ in cache.all_arrays(a)]  # the flags in _progress/ too
    assert names == [n for n, _ in cache.all_arrays(b)], got
    for name in names:
        x, y = a[name][...], b[name][...]
        assert x.dtype == y.dtype and x.shape == y.shape, f"{got}/{name}"
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{got}/{name}"
        assert x.tobytes() == y.tobytes(), f"{got}/{name}: not bit-identical"
        assert _normalized(a[name].attrs, got_root) == _normalized(b[name].attrs, want_root)


def _assert_nothing_incomplete_taken_for_complete(root: Path, ref_root: Path) -> dict:
    """Every store that says complete: true is whole (chunk flags, every chunk decodes, no
    chunk lost, consolidated metadata) and equals the uninterrupted run's store; every other
    one is incomplete for the pipeline too. Returns {relative path: complete}."""
    reference = _stores(ref_root)
    state = {}
    for rel, store in _stores(root).items():
        attrs = _raw_attrs(store)
        complete = bool(attrs and attrs.get("complete"))
        url = str(store)
        assert cache.is_complete(url) == complete, rel
        if not complete:
            assert not cache.is_usable(url), rel
            state[rel] = False
            continue
        meta = json.loads((store / "zarr.json").read_text())
        assert meta.get("consolidated_metadata"), f"{rel}: complete before consolidated"
        assert cache.verify_group(url) == [], rel
        if rel.startswith("transition/"):
            assert zarr.open_group(url, mode="r")[PROGRESS][...].all(), rel
            assert corrupt_chunks(url) == set(), rel  # no outcome chunk lost either
        assert rel in reference, f"{rel}: a complete store the uninterrupted run lacks"
        _assert_same_store(store, root, reference[rel], ref_root)
        state[rel] = True
    return state


def _flagged_chunk_files(store: Path) -> dict[str, tuple[int, bytes] | None]:
    """Every file (data of every per-chunk array, and the flag) of every chunk whose flag is
    set: (mtime_ns, bytes), or None where no file exists (a chunk all fill value: zarr writes
    none, and must not write one later either)."""
    if not all((store / p / "zarr.json").exists() for p in ("", PROGRESS)):
        return {}  # no template yet (or the debris of a killed creation)
    group = zarr.open_group(str(store), mode="r")
    flags = group[PROGRESS][...]
    arrays = [arr for _, arr in cache.all_arrays(group)
              if arr.cdata_shape[:flags.ndim] == flags.shape]  # flags, next_state, outcome, ...
    out = {}
    for index in zip(*np.nonzero(flags), strict=True):
        for arr in arrays:
            extra = (0,) * (arr.ndim - flags.ndim)  # next_state: the one state_dim chunk
            key = arr.metadata.encode_chunk_key(tuple(int(i) for i in index) + extra)
            path = store / arr.path / key
            out[f"{arr.path}/{key}"] = ((path.stat().st_mtime_ns, path.read_bytes())
                                        if path.exists() else None)
    return out


def _phase(root: Path, state: dict, n_stores: int) -> str:
    """Where a kill landed, judged from what it left behind."""
    transition = [p for p in _stores(root) if p.startswith("transition/")]
    if not transition:
        return "startup (no store yet)"
    store = root / transition[0]
    attrs = _raw_attrs(store) or {}
    if not attrs.get("template_complete"):
        return "store creation"
    if not attrs.get("complete"):
        flags = zarr.open_group(str(store), mode="r")[PROGRESS][...]
        if not flags.any():
            return f"cluster startup (template complete, 0/{flags.size} chunks)"
        return (f"simulation ({int(flags.sum())}/{flags.size} chunks)" if not flags.all()
                else "finalization (all chunks, not marked complete)")
    done = sum(state.values())
    if done < n_stores:
        return f"downstream stages ({done}/{n_stores} stores complete)"
    return "downstream: bifurcation, figures, report (all stores complete)"


def _transition(root: Path) -> Path | None:
    found = sorted((root / "transition").glob("*.zarr"))
    return found[0] if found else None


def _n_flags(root: Path) -> int:
    """Chunk flags written so far (not zarr's temporary files of writes in flight)."""
    store = _transition(root)
    return 0 if store is None else sum(
        p.name.isdigit() for p in store.glob(f"{PROGRESS}/c/*/*"))


def _transition_complete(root: Path) -> bool:
    store = _transition(root)
    return store is not None and bool((_raw_attrs(store) or {}).get("complete"))


def _n_derived_complete(root: Path) -> int:
    return sum(bool((_raw_attrs(p) or {}).get("complete")) for rel, p in _stores(root).items()
               if not rel.startswith("transition/"))


def _wait_for(proc: subprocess.Popen, condition, deadline: float) -> bool:
    """Poll ``condition`` until it holds (True) or the run has ended (False)."""
    while not condition():
        if proc.poll() is not None:
            return condition()
        assert time.monotonic() < deadline, "the run hangs"
        time.sleep(0.01)
    return True


@dataclass(frozen=True)
class Timeline:
    """An uninterrupted run, in seconds after its job started (Hydra's .hydra/ appears:
    imports and config composition done)."""

    first_chunk: float
    transition_done: float
    first_derived: float  #: its first derived store (viable) complete
    derived_done: float  #: all derived stores complete
    end: float
    n_derived: int


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted run, watched: its store root, its timeline, its report."""
    base = tmp_path_factory.mktemp("reference")
    root, run_dir = base / "cache", base / "run"
    proc, log = _start(root, run_dir)
    deadline = time.monotonic() + TIMEOUT_S
    # viable, 2 modes x 2 noise levels, 2 thresholds, bifurcation (checked below)
    n_derived = 8
    marks = []
    for condition in (lambda: (run_dir / ".hydra").is_dir(), lambda: _n_flags(root) > 0,
                      lambda: _transition_complete(root), lambda: _n_derived_complete(root) > 0,
                      lambda: _n_derived_complete(root) == n_derived,
                      lambda: proc.poll() is not None):
        assert _wait_for(proc, condition, deadline), log.read_text()[-4000:]
        marks.append(time.monotonic())
    _finish(proc, log)
    assert len(_stores(root)) == 1 + n_derived
    timeline = Timeline(*(m - marks[0] for m in marks[1:]), n_derived=n_derived)
    return root, timeline, json.loads((run_dir / "report.json").read_text())


def _same_results(rep: dict, rep_root: Path, want: dict, want_root: Path) -> None:
    for key in ("counts", "fractions", "hypervolume", "thresholds", "outcomes"):
        assert rep[key] == want[key], key
    assert _normalized(rep["stores"], rep_root) == _normalized(want["stores"], want_root)
    assert _normalized(rep["robust"], rep_root) == _normalized(want["robust"], want_root)


# Where the ten kills aim: each at a random moment (seeded) within a stage, as a fraction of
# that stage's duration in the uninterrupted run, timed from what the run has done so far
# (startup jitters by more than the simulation of 64 chunks lasts, and a run that finds the
# transition store complete starts no cluster at all). Each resumed run starts where the
# previous one was killed: the four simulation kills, each within half the simulation's
# duration after the run's first chunk, together cover about the whole simulation; an aim
# already passed (the store complete) moves on to the next stage.
AIMS = ("startup", "startup", "simulation", "simulation", "simulation", "simulation",
        "derived", "derived", "figures", "figures")
STAGES = ("startup", "simulation", "derived", "figures")


@pytest.mark.slow
@pytest.mark.soak  # fault injection, minutes: pytest -m soak (not in CI)
def test_sigkill_at_random_moments_then_resume_is_bit_identical(tmp_path, reference):
    """Kill the whole run (SIGKILL to its process group: driver and Dask worker) ten times in
    a row at random moments -- template creation and cluster startup, simulation, derived
    stores, figures -- resuming each time. After every kill, no store that says complete is
    anything but whole and identical to the uninterrupted run's, and no chunk flagged
    complete is ever written again; the final run's stores equal the uninterrupted run's,
    bit for bit."""
    ref_root, tl, ref_report = reference
    root = tmp_path / "cache"
    rng = random.Random(0)
    seen: dict[str, tuple[int, bytes] | None] = {}  # chunk files of flagged chunks
    phases = []
    for k, aim in enumerate(AIMS):
        run_dir = tmp_path / f"run{k}"
        flags_before, derived_before = _n_flags(root), _n_derived_complete(root)
        passed = {"startup": _transition_complete(root), "simulation": _transition_complete(root),
                  "derived": derived_before == tl.n_derived, "figures": False}
        aim = next(a for a in STAGES[STAGES.index(aim):] if not passed[a])
        proc, log = _start(root, run_dir)
        deadline = time.monotonic() + TIMEOUT_S
        u = rng.random()
        alive = _wait_for(proc, lambda d=run_dir: (d / ".hydra").is_dir(), deadline)
        if aim == "startup":  # plan and template, cluster and worker startup
            delay = u * tl.first_chunk
        elif aim == "simulation":  # within half the simulation after the run's first chunk
            alive = alive and _wait_for(
                proc, lambda b=flags_before: _n_flags(root) > b, deadline)
            delay = u * 0.5 * (tl.transition_done - tl.first_chunk)
        elif aim == "derived":
            # once the run has completed one more derived store: in computing or writing the
            # next one (a fraction of the time per derived store)
            alive = alive and _wait_for(
                proc, lambda b=derived_before: _n_derived_complete(root) > b, deadline)
            delay = u * (tl.derived_done - tl.first_derived) / (tl.n_derived - 1)
        else:  # bifurcation, figures, report: once every store is complete
            alive = alive and _wait_for(
                proc, lambda: _n_derived_complete(root) == tl.n_derived, deadline)
            delay = u * (tl.end - tl.derived_done)
        try:
            proc.wait(timeout=delay if alive else 0)
            assert proc.returncode == 0, log.read_text()[-4000:]
            what = "finished before the kill"
        except subprocess.TimeoutExpired:
            _kill_group(proc)
            what = "killed"
        state = _assert_nothing_incomplete_taken_for_complete(root, ref_root)
        phases.append(f"{aim:>10} +{delay:5.2f} s: {what} -- "
                      f"{_phase(root, state, 1 + tl.n_derived)}")
        for rel in (p for p in _stores(root) if p.startswith("transition/")):
            now = {f"{rel}/{n}": v for n, v in _flagged_chunk_files(root / rel).items()}
            rewritten = [name for name, before in seen.items()
                         if now.get(name, "gone") != before]
            assert not rewritten, f"kill {k}: flagged complete, then written again: {rewritten}"
            seen.update(now)
    print("\n".join(["", f"uninterrupted: {tl}", *phases]))
    assert any("simulation (" in p for p in phases), phases  # kills did land mid-simulation
    assert any("downstream stages" in p for p in phases), phases  # ... and in derived stores

    proc, log = _start(root, tmp_path / "final")
    _finish(proc, log)
    state = _assert_nothing_incomplete_taken_for_complete(root, ref_root)
    assert state == {rel: True for rel in _stores(ref_root)}, state  # every store, complete
    final = {}
    for rel in (p for p in _stores(root) if p.startswith("transition/")):
        final.update({f"{rel}/{n}": v for n, v in _flagged_chunk_files(root / rel).items()})
    assert len(final) == len(seen)
    assert not [name for name, before in seen.items() if final[name] != before]  # none redone
    report = json.loads((tmp_path / "final" / "report.json").read_text())
    _same_results(report, root, ref_report, ref_root)
    # the same cached figures, each whole (its digest beside it matches)
    figures = sorted(p.name for p in (root / "figures").iterdir() if p.suffix == ".png")
    assert figures == sorted(p.name for p in (ref_root / "figures").iterdir()
                             if p.suffix == ".png")
    assert all(files.read_checked(str(root / "figures" / name)) is not None
               for name in figures)


def _run_pair(root: Path, tmp_path: Path, tag: str, *extra: str) -> list[tuple[str, dict]]:
    """Two runs of one config on one store root, started at the same moment."""
    started = [_start(root, tmp_path / f"{tag}{i}", *extra) for i in (1, 2)]
    logs = [_finish(proc, log) for proc, log in started]
    return [(text, json.loads((tmp_path / f"{tag}{i}" / "report.json").read_text()))
            for i, text in zip((1, 2), logs, strict=True)]


def _assert_valid_root(root: Path) -> None:
    for rel, store in _stores(root).items():
        assert cache.is_complete(str(store)), rel
        assert cache.verify_group(str(store)) == [], rel
        if rel.startswith("transition/"):
            assert corrupt_chunks(str(store)) == set(), rel


@pytest.mark.slow
@pytest.mark.soak  # a minute: pytest -m soak (CI keeps the concurrent force runs below)
def test_two_concurrent_runs_on_one_cache(tmp_path, reference):
    """Both finish, report the same counts and stores, the stores are complete and clean and
    equal a single-process run's bit for bit; exactly one of the two creates the transition
    store (the other resumes it or reuses it, never "starts over")."""
    ref_root, _, ref_report = reference
    root = tmp_path / "cache"
    (text1, rep1), (text2, rep2) = _run_pair(root, tmp_path, "run")
    for text in (text1, text2):
        assert "starting over" not in text, text[-4000:]
    created = sum("(no store with this key" in t.split("stage transition", 1)[1].split("\n")[0]
                  for t in (text1, text2))
    assert created == 1, (text1[-2000:], text2[-2000:])
    _same_results(rep1, root, rep2, root)
    assert rep1["stores"] == rep2["stores"]
    _same_results(rep1, root, ref_report, ref_root)
    _assert_valid_root(root)
    assert sorted(_stores(root)) == sorted(_stores(ref_root))
    for rel, store in _stores(root).items():
        _assert_same_store(store, root, _stores(ref_root)[rel], ref_root)

    # a tiny grid: the two runs reach the template and the derived stores at the same moment
    tiny = tmp_path / "tiny"
    (a, ra), (b, rb) = _run_pair(tiny, tmp_path, "tiny", "grid=16")
    assert "starting over" not in a + b
    _same_results(ra, tiny, rb, tiny)
    _assert_valid_root(tiny)


@pytest.mark.slow
def test_two_concurrent_tiny_runs_on_one_cache(tmp_path):
    """CI's share of the test above: on a tiny grid the two runs reach the template and the
    derived stores at the same moment; exactly one creates the transition store, both
    report the same, and every store is complete and clean."""
    root = tmp_path / "tiny"
    (a, ra), (b, rb) = _run_pair(root, tmp_path, "tiny", "grid=16")
    assert "starting over" not in a + b
    created = sum("(no store with this key" in t.split("stage transition", 1)[1].split("\n")[0]
                  for t in (a, b))
    assert created == 1, (a[-2000:], b[-2000:])
    _same_results(ra, root, rb, root)
    assert ra["stores"] == rb["stores"]
    _assert_valid_root(root)


def _normal_runs_during(proc: subprocess.Popen, root: Path, tmp_path: Path, tag: str,
                        deadline: float) -> list[tuple[str, dict]]:
    """Normal runs of the same config, one after the other, for as long as ``proc`` runs
    (at least one); each must exit 0."""
    done = []
    while not done or proc.poll() is None:
        assert time.monotonic() < deadline, "the force run hangs"
        run_dir = tmp_path / f"{tag}{len(done)}"
        text = _finish(*_start(root, run_dir))
        done.append((text, json.loads((run_dir / "report.json").read_text())))
    return done


@pytest.mark.slow
@pytest.mark.soak  # about a minute: pytest -m soak (not in CI)
def test_force_run_beside_normal_runs_of_the_same_config(tmp_path, reference):
    """A force=true run recomputes every store of a config while normal runs of that config
    read them, one after another, all the time: every normal run exits 0 and reuses every
    store (the complete stores stay in place; the force run writes its replacements beside
    them and swaps each in whole), the force run computes every chunk, and the stores
    afterwards equal the uninterrupted run's, with no staging debris left. (Before: the force
    run removed the complete store at its start; a normal run then crashed reading it, or
    found the force run's half-filled template and computed chunks itself.)"""
    _force_beside_normal(tmp_path, reference, n_force=1)


@pytest.mark.slow
@pytest.mark.soak  # minutes: pytest -m soak (not in CI)
def test_two_force_runs_beside_normal_runs_three_times(tmp_path, reference):
    """The same, with two force=true runs of the config at once, three rounds in a row."""
    for round_ in range(3):
        _force_beside_normal(tmp_path / f"round{round_}", reference, n_force=2)


def _force_beside_normal(tmp_path: Path, reference, n_force: int) -> None:
    import shutil
    import threading

    ref_root, _, ref_report = reference
    root = tmp_path / "cache"
    shutil.copytree(ref_root, root)
    forces = [_start(root, tmp_path / f"force{i}", "force=true") for i in range(n_force)]
    deadline = time.monotonic() + TIMEOUT_S * n_force
    results: dict[int, list] = {}
    errors: list[BaseException] = []

    def loop(i: int) -> None:
        try:
            results[i] = _normal_runs_during(forces[-1][0], root, tmp_path, f"normal{i}_",
                                             deadline)
        except BaseException as exc:  # reported below, in the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=loop, args=(i,)) for i in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    force_texts = [_finish(proc, log) for proc, log in forces]
    assert not errors, errors[0]
    for i, text in enumerate(force_texts):
        rep = json.loads((tmp_path / f"force{i}" / "report.json").read_text())
        status = rep["stages"]["transition"]
        # a force run that waited for another one's staging copy may reuse it (derived stores)
        assert status["chunks_computed"] == status["chunks_total"] > 0, text[-3000:]
        _same_results(rep, root, ref_report, ref_root)
    normal = [r for runs in results.values() for r in runs]
    assert len(normal) >= 2
    for text, rep in normal:
        assert all(rep["stages"][name]["action"] == "reused"
                   for name in ("transition", "viable", "robust")), (rep["stages"], text[-3000:])
        _same_results(rep, root, ref_report, ref_root)
    _assert_valid_root(root)
    assert not list(root.glob(f"*/*{locks.STAGING}*")), "staging debris left"
    assert sorted(_stores(root)) == sorted(_stores(ref_root))
    for rel, store in _stores(root).items():
        _assert_same_store(store, root, _stores(ref_root)[rel], ref_root)


class Killed(BaseException):
    """Stands for a SIGKILL at a chosen moment inside an in-process run."""


@pytest.mark.slow
@pytest.mark.parametrize("moment", ["first write", "finalization", "removal"])
def test_kills_at_moments_too_short_to_hit_at_random(make_cfg, tmp_path, monkeypatch, moment):
    """In-process runs "killed" (an exception no handler catches) at three moments of a few
    milliseconds: (1) while zarr writes a new store's first file (zarr.json goes to a
    temporary file, then is renamed): a directory without zarr.json; (2) between the
    consolidation of the finished transition store and its complete flag; (3) while a
    force=true run removes the old store it has swapped its replacement for. The next run
    must neither fail on the debris (zarr's exclusive create refuses a non-empty directory:
    it used to be taken for another run's store, which then could not be opened, run after
    run), nor recompute
    a chunk of a store that only lacks its flag, nor take half a removed store for complete
    (its missing chunks read back as fill values and pass every check); the half-removed old
    store is staging debris beside the complete new one, which the next run reuses and
    cleans up."""
    from fsspec.implementations.local import LocalFileSystem

    from pipeline.engine.plan import resolve
    from pipeline.run import run
    from pipeline.stages.transition.store import transition_ref

    tiny = ("model=slip", "grid=20", "transition.chunk_points=100", "robust.eta_deg=[5]",
            "figures.dpi=20")
    cfg = make_cfg(*tiny)
    url = transition_ref(resolve(cfg)).url
    store = Path(url)
    clean = tmp_path / "clean" / "transition" / store.name  # an uninterrupted run's store
    run(make_cfg(*tiny, store=tmp_path / "clean"), out_dir=tmp_path / "run0")
    if moment == "first write":
        store.mkdir(parents=True)
        (store / f"zarr.{'0' * 32}.partial").write_text('{"zarr_format"')
    elif moment == "finalization":
        real = zarr.consolidate_metadata

        def consolidated_then_killed(*args, **kwargs):
            real(*args, **kwargs)
            raise Killed

        monkeypatch.setattr(zarr, "consolidate_metadata", consolidated_then_killed)
        with pytest.raises(Killed):
            run(cfg, out_dir=tmp_path / "run1")
        monkeypatch.undo()
        assert not cache.is_complete(url)
        assert zarr.open_group(url, mode="r")[PROGRESS][...].all()
        chunks = {p: (p.stat().st_mtime_ns, p.read_bytes())
                  for p in store.glob("*/c/**/*") if p.is_file()}
    else:
        run(cfg, out_dir=tmp_path / "run1")
        real_rm = LocalFileSystem.rm

        def killed_midway(self, path, recursive=False, **kwargs):
            if not recursive:
                return real_rm(self, path, recursive=recursive, **kwargs)
            files = sorted(p for p in Path(path).rglob("*") if p.is_file())
            for f in files[:len(files) // 2]:  # rmtree got halfway
                f.unlink()
            raise Killed

        monkeypatch.setattr(LocalFileSystem, "rm", killed_midway)
        with pytest.raises(Killed):
            run(make_cfg(*tiny, "force=true"), out_dir=tmp_path / "run2")
        monkeypatch.undo()
        for fd in locks._staging_locks.values():  # what the kernel does when a run dies
            os.close(fd)
        locks._staging_locks.clear()
        assert cache.is_usable(url)  # the replacement, swapped in before the removal
        debris = list(store.parent.glob(f"{store.name}{locks.STAGING}*"))
        assert len(debris) == 1 and not cache.exists(str(debris[0]))  # half removed
    if moment == "first write":
        assert not cache.exists(url) and store.is_dir()  # debris: no zarr.json
    rep = run(cfg, out_dir=tmp_path / "run3")
    status = rep["stages"]["transition"]
    if moment == "removal":
        assert status["chunks_computed"] == 0, status
        assert not list(store.parent.glob(f"*{locks.STAGING}*"))
    elif moment == "finalization":
        assert status["chunks_computed"] == 0, status
        assert chunks == {p: (p.stat().st_mtime_ns, p.read_bytes())
                          for p in store.glob("*/c/**/*") if p.is_file()}
    else:
        assert status["chunks_computed"] == status["chunks_total"], status
    assert cache.is_usable(url) and corrupt_chunks(url) == set()
    _assert_same_store(store, tmp_path / "cache", clean, tmp_path / "clean")


@pytest.mark.parametrize(("sig", "code", "processes"), [
    pytest.param(signal.SIGINT, 130, "true", marks=pytest.mark.soak),  # Ctrl-C: -m soak
    (signal.SIGTERM, 143, "true"), (signal.SIGTERM, 143, "false")])
def test_an_interrupted_run_says_one_line_and_resumes(tmp_path, sig, code, processes):
    """Ctrl-C (SIGINT to the whole process group) or SIGTERM while the map is computed: one
    line, exit 130 / 143, the workers (processes or threads) shut down with the driver; the
    rerun resumes."""
    args = [sys.executable, "-m", "pipeline", "model=nslip", "grid=400",
            "transition.chunk_points=2000", f"store.root={tmp_path / 'cache'}",
            f"hydra.run.dir={tmp_path / 'run'}", "robust.eta_deg=[]",
            f"cluster.processes={processes}"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CI": "true"}
    # as a terminal's foreground job: SIGINT handled (a background shell, CI's perhaps, starts
    # its children with SIGINT ignored, and Python then keeps ignoring it)
    proc = subprocess.Popen(args, cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not list((tmp_path / "cache" / "transition").glob(f"*/{PROGRESS}/c/*/*")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.2)  # until the first chunks are in
    os.killpg(proc.pid, sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines == ["interrupted; rerun the same command to resume (complete chunks and "
                     "stores are kept)"], err
    again = run_cli(*args[3:], cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "resumed an incomplete store" in again.stdout
