"""Running a study: samples of one twin packed as batched worlds, in-process or on a Dask
cluster, every finished batch written at once, nothing recomputed on resume.

Layout of a run folder::

    DIR/study.toml           the study as run (design, preset, conditions, seeds)
    DIR/batches/b00000.nc    one netCDF file per finished batch (written to a temporary
                             name, then renamed: a killed run leaves no half file)
    DIR/results.nc           all batches merged, once every sample is done

A batch that fails as a whole (a NaN in one world stops the simulation) is rerun sample by
sample, so one bad sample is recorded with ``status`` = "failed" and its message, and the
others go on.  Samples a twin cannot measure (heap not at rest, orifice clogged) carry the
twin's own status.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr

from demwarp.simulation import resolve_device
from twins import Twin, get_twin
from twins.common import KEY_DIGITS, PARAMETERS, to_jsonable

from .designs import StudySpec

# ------------------------------------------------------------------------------ provenance
def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance(spec: StudySpec, preset: str, device_name: str, wall_s: float) -> dict:
    import warp

    import demwarp

    twin = get_twin(spec.twin)
    chosen, paper = twin.get_preset(preset), twin.presets.get("paper")
    changes = chosen.changes(paper) if chosen is not None and paper is not None else {}
    date = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    return {"Conventions": "CF-1.10",
            "title": f"demwarp {twin.instrument} study {spec.name!r}, preset {preset}",
            "history": f"{date}: demwarp {demwarp.__version__} study run",
            "source": f"demwarp {demwarp.__version__} (NVIDIA Warp {warp.__version__}) "
                      f"discrete element simulations",
            "study": spec.name, "twin": spec.twin, "preset": preset, "design": spec.design,
            "preset_changes": json.dumps(changes),
            "demwarp_version": demwarp.__version__, "git_commit": git_commit(),
            "warp_version": warp.__version__, "device": device_name,
            "host": platform.node(), "seeds": np.asarray(spec.seeds, np.int64),
            "date": date, "wall_time_s": float(wall_s)}


_UNIT_SUFFIXES = ("_kg_m3", "_g_s", "_mm_s", "_deg", "_mm", "_rpm", "_pct", "_g", "_s")


def long_name(key: str) -> str:
    """A measure's name as words: its unit suffix dropped, underscores as spaces
    (``angle_of_repose_deg`` -> ``angle of repose``)."""
    for suffix in _UNIT_SUFFIXES:
        if key.endswith(suffix) and len(key) > len(suffix):
            key = key[: -len(suffix)]
            break
    return key.replace("_", " ")


# ------------------------------------------------------------------------------ samples
def sample_table(spec: StudySpec, limit: int | None = None):
    """The study's samples: design rows x replicate seeds, as (inputs n x d, names,
    seeds); the first ``limit`` of them if given.  A design point that recurs (the
    centre points of a response-surface design) takes new seeds at each recurrence, the
    k-th its seeds + k (max seed + 1), so that replicates are runs of their own and
    their spread is the pure error, not zero."""
    X, names = spec.sample()
    X = np.asarray(X, float)
    seeds = np.asarray(spec.seeds, int)
    Xs = np.repeat(X, len(seeds), axis=0)
    seen: dict[bytes, int] = {}
    shift = []
    for row in X:
        key = np.ascontiguousarray(row).tobytes()
        shift.append(seen.get(key, 0))
        seen[key] = shift[-1] + 1
    ss = (np.tile(seeds, len(X))
          + np.repeat(np.asarray(shift, int), len(seeds)) * (int(seeds.max()) + 1))
    if limit is not None:
        if limit < 1:
            raise ValueError(f"--limit must be >= 1, got {limit!r}")
        Xs, ss = Xs[:limit], ss[:limit]
    return Xs, list(names), ss


def _records_to_dataset(records, idx, X, names, seeds, twin: Twin, conditions) -> xr.Dataset:
    """One batch's records as a Dataset along ``sample`` (index ``idx``)."""
    flat = [twin.flatten(rec) if rec.get("status") != "failed" else {} for rec in records]
    layout = {}
    for f in flat:
        for key, (val, unit, dim) in f.items():
            width = len(val) if dim else 0
            old = layout.get(key, (unit, dim, 0))
            layout[key] = (unit, dim, max(old[2], width))
    data = {}
    for key, (unit, dim, width) in layout.items():
        arr = np.full((len(records), width) if dim else len(records), np.nan)
        for i, f in enumerate(flat):
            if key in f:
                val = f[key][0]
                if dim:
                    arr[i, : len(val)] = [np.nan if v is None else float(v) for v in val]
                else:
                    arr[i] = np.nan if val is None else float(val)
        data[key] = ((("sample", dim) if dim else ("sample",)), arr,
                     {"units": unit, "long_name": long_name(key)})
    status = np.array([str(rec.get("status", "ok")) for rec in records], dtype=object)
    message = np.array([str(rec.get("reason", "") or rec.get("message", "")) for rec in records],
                       dtype=object)
    data["status"] = (("sample",), status, {"long_name": "ok, or why a sample has no value"})
    data["message"] = (("sample",), message, {"long_name": "failure or status message"})
    data["n_particles"] = (("sample",), np.array([rec.get("n_particles", -1) for rec in records],
                                                 dtype=np.int64), {"units": "1"})
    coords = {"sample": ("sample", np.asarray(idx, np.int64)),
              "seed": ("sample", np.asarray(seeds, np.int64))}
    for k, name in enumerate(names):
        coords[name] = ("sample", np.asarray(X[:, k], float))
    cond = twin.condition_name
    if cond and conditions.get(cond) is not None:
        coords[cond] = (cond, np.asarray(conditions[cond], float))
    flag = None if twin.condition is None else twin.condition.flag
    if flag in data:
        # CF: the flag describes the measures along the condition, which name it
        data[flag][2].update(flag_values=np.array([0.0, 1.0]),
                             flag_meanings=f"not_{flag} {flag}")
        for key, (dims, _, attrs) in data.items():
            if key != flag and dims == ("sample", cond):
                attrs["ancillary_variables"] = flag
    # every other extra dimension (the heap's views) gets an index coordinate
    for unit, dim, width in layout.values():
        if dim and dim not in coords:
            coords[dim] = (dim, np.arange(width, dtype=np.int64),
                           {"long_name": f"{dim} index", "units": "1"})
    return xr.Dataset(data, coords=coords)


def _failed_record(message: str) -> dict:
    return {"status": "failed", "message": message}


PER_WORKER_GPU = "cuda:worker"
"""Device name meaning: the GPU of this Dask worker (worker i of a local GPU cluster uses
cuda:i; see :func:`local_gpu_cluster`)."""


def worker_device(device: str | None) -> str | None:
    """``device``, with :data:`PER_WORKER_GPU` resolved to ``cuda:<worker name>`` inside a
    Dask worker (``cuda:0`` outside one)."""
    if device != PER_WORKER_GPU:
        return device
    try:
        from dask.distributed import get_worker

        return f"cuda:{int(get_worker().name)}"
    except (ImportError, ValueError):
        return "cuda:0"


def local_gpu_cluster(n_gpus: int | None = None):
    """A local Dask cluster with one single-threaded worker process per GPU, named 0 to
    n-1, so that with ``device=PER_WORKER_GPU`` worker i runs its batches on cuda:i.
    The scheduler hands each batch to whichever worker is free, so no GPU idles while
    batches remain.  ``n_gpus``: default every CUDA device Warp sees."""
    from dask.distributed import LocalCluster

    if n_gpus is None:
        import warp as wp

        n_gpus = wp.get_cuda_device_count()
    if int(n_gpus) < 1:
        raise ValueError(f"need at least one GPU for a GPU cluster, got {n_gpus!r}")
    return LocalCluster(n_workers=int(n_gpus), threads_per_worker=1, processes=True,
                        silence_logs=logging.ERROR,
                        dashboard_address=":0")


def slurm_gpu_cluster(n_jobs: int, *, walltime: str = "04:00:00", memory: str = "16GB",
                      cpus: int = 4, directives=(), scale: bool = True):
    """A dask-jobqueue ``SLURMCluster`` of ``n_jobs`` batch jobs, each one single-threaded
    worker with one GPU (``#SBATCH --gres=gpu:1``; SLURM makes it that job's ``cuda:0``,
    so run the study with ``device="cuda"``).  ``directives``: extra ``#SBATCH`` options
    such as ``"--partition=gpu"`` or ``"--account=proj"``; ``cpus``, ``memory``,
    ``walltime``: each job's request.  ``scale=False`` builds it without submitting (to
    inspect ``job_script()``).  Needs ``pip install 'demwarp[slurm]'``."""
    if int(n_jobs) < 1:
        raise ValueError(f"need at least one SLURM job, got {n_jobs!r}")
    try:
        from dask_jobqueue import SLURMCluster
    except ImportError as e:
        raise RuntimeError("a SLURM cluster needs dask-jobqueue: "
                           "pip install 'demwarp[slurm]'") from e
    cluster = SLURMCluster(cores=1, processes=1, job_cpu=int(cpus), memory=memory,
                           walltime=walltime,
                           job_extra_directives=["--gres=gpu:1", *directives],
                           scheduler_options={"dashboard_address": ":0"})
    if scale:
        cluster.scale(jobs=int(n_jobs))
    return cluster


def run_batch(twin: str, preset: str, idx, X, names, seeds, conditions: dict,
              device: str | None = None) -> xr.Dataset:
    """Run samples ``idx`` (rows of X) as worlds of one simulation; if that fails, run
    them one by one so that only the bad ones are lost.  Returns the batch Dataset (with
    attribute ``device``)."""
    import demwarp

    demwarp.init_warp()         # in a Dask worker, this is its first touch of Warp
    device = worker_device(device)
    model = get_twin(twin)
    sets = [dict(zip(names, map(float, row))) for row in X]
    cond = model.condition_name
    given = {cond: conditions[cond]} if cond and conditions.get(cond) is not None else None

    def fn(sets, *, preset, seeds, device):
        return model.run_batch(sets, conditions=given, preset=preset, seeds=seeds, device=device)

    t0 = time.perf_counter()
    try:
        records = fn(sets, preset=preset, seeds=[int(s) for s in seeds], device=device)
    except Exception as batch_error:  # noqa: BLE001 - isolate the failing samples
        if len(sets) == 1:
            records = [_failed_record(f"{type(batch_error).__name__}: {batch_error}")]
        else:
            records = []
            for s, seed in zip(sets, seeds):
                try:
                    records += fn([s], preset=preset, seeds=[int(seed)], device=device)
                except Exception as e:  # noqa: BLE001
                    records.append(_failed_record(f"{type(e).__name__}: {e}"))
    ds = _records_to_dataset(records, idx, X, names, seeds, model, conditions)
    dev = next((str(r["device"]) for r in records if r.get("device")), str(device))
    ds.attrs.update(device=dev, wall_time_s=time.perf_counter() - t0)
    peak = _peak_memory(resolve_device(device))
    if peak is not None:  # the process's high-water mark so far
        ds.attrs["peak_memory_bytes"] = peak
    return ds


# ------------------------------------------------------------------------------ the run
def _write_atomic(ds: xr.Dataset, path: Path) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    ds.to_netcdf(tmp)
    os.replace(tmp, path)


def default_batch_size(device: str | None) -> int:
    if device == PER_WORKER_GPU:
        return 256
    return 256 if resolve_device(device).is_cuda else 16


PROBE_SAMPLES = 16
"""On a GPU without ``batch_size``, the first batch's size: its memory sets the others'."""


def memory_batch_size(probe_samples: int, probe_peak_bytes: int, card_bytes: int, *,
                      fraction: float = 0.6, lo: int = PROBE_SAMPLES, hi: int = 1024) -> int:
    """Samples per batch that fill ``fraction`` of a card's memory, from a batch of
    ``probe_samples`` that peaked at ``probe_peak_bytes`` (taken as proportional: the
    fixed part makes it an underestimate), within [lo, hi]. ``hi`` keeps a batch short
    enough that an interrupted run loses little (a batch is the unit of resumption)."""
    if probe_samples < 1 or probe_peak_bytes <= 0 or card_bytes <= 0:
        raise ValueError(f"memory_batch_size needs positive sizes, got {probe_samples!r} "
                         f"samples, {probe_peak_bytes!r} and {card_bytes!r} bytes")
    per_sample = probe_peak_bytes / probe_samples
    return int(min(hi, max(lo, fraction * card_bytes // per_sample)))


def _peak_memory(device) -> int | None:
    """The device's memory-pool high-water mark [bytes] (None on a CPU or without a pool)."""
    import warp as wp

    dev = wp.get_device(device)
    if not dev.is_cuda or not wp.is_mempool_enabled(dev):
        return None
    return int(wp.get_mempool_used_mem_high(dev))


MANIFEST = "run.json"


def _design_hash(X: np.ndarray, names, seeds, digits: int | None = KEY_DIGITS) -> str:
    """The design's fingerprint in a study's manifest: its parameter names, samples (to
    ``digits`` significant digits, so that a design of log-scaled levels computed by
    another machine's libraries still resumes) and seeds.  ``digits=None`` gives the
    exact-bytes fingerprint of older manifests (before 2026-12-24), still accepted."""
    h = hashlib.sha1()
    h.update(json.dumps(list(names)).encode())
    if digits is None:
        h.update(np.ascontiguousarray(X, dtype=np.float64).tobytes())
    else:
        h.update(json.dumps(to_jsonable(np.asarray(X, dtype=np.float64), digits)).encode())
    h.update(np.ascontiguousarray(seeds, dtype=np.int64).tobytes())
    return h.hexdigest()


def check_study(spec: StudySpec, preset: str, *, limit: int | None = None,
                batch_size: int | None = None) -> None:
    """Refuse, before anything runs, a study its twin cannot run: an unknown preset, a
    parameter the catalogue does not know or in other units, bounds or levels outside
    the catalogue's range (the study's own checks refuse another twin's conditions), a
    ``limit`` or ``batch_size`` below 1."""
    if limit is not None and limit < 1:
        raise ValueError(f"--limit must be >= 1, got {limit!r}")
    if batch_size is not None and (isinstance(batch_size, bool) or int(batch_size) < 1):
        raise ValueError(f"--batch-size must be >= 1, got {batch_size!r}")
    twin = get_twin(spec.twin)
    twin.get_preset(preset)
    for p in spec.parameters:
        if p.name not in PARAMETERS:
            raise ValueError(f"parameter {p.name!r} is not one the {spec.twin} twin takes; "
                             f"the parameters are {', '.join(PARAMETERS)}")
        entry = PARAMETERS[p.name]
        for v in (p.levels or ()) + tuple(p.bounds or ()):
            try:
                entry.check(v)
            except ValueError as e:
                raise ValueError(f"parameter {p.name!r}: {e}") from None
        if p.units != entry.unit:
            raise ValueError(f"parameter {p.name!r}: units {p.units!r}, but the {spec.twin} "
                             f"twin takes it in {entry.unit!r}")
    X, names = spec.sample()
    for j, name in enumerate(names):
        for v in (float(X[:, j].min()), float(X[:, j].max())):
            try:
                PARAMETERS[name].check(v)
            except ValueError as e:
                raise ValueError(f"design {spec.design!r} puts a sample outside the allowed "
                                 f"range: {e}") from None


def _manifest(spec: StudySpec, preset: str, X, names, seeds) -> dict:
    import demwarp

    return {"study": spec.to_dict(), "twin": spec.twin, "preset": preset,
            "design_hash": _design_hash(X, names, seeds), "n_samples": int(len(X)),
            "demwarp_version": demwarp.__version__, "git_commit": git_commit()}


def _check_manifest(out: Path, manifest: dict, legacy_hash: str = "") -> None:
    """Refuse to resume into a folder that holds another study, naming what differs
    (a manifest's exact-bytes ``legacy_hash`` of the same design counts as the same)."""
    path = out / MANIFEST
    if not path.exists():
        if any((out / "batches").glob("*.nc")):
            raise ValueError(f"{out} holds batches but no {MANIFEST}: it was not written by "
                             f"this version; use a new --out folder")
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path} is unreadable ({e}); use a new --out folder") from None
    diffs = []
    if legacy_hash and old.get("design_hash") == legacy_hash:
        old["design_hash"] = manifest["design_hash"]
    for key in ("twin", "preset", "n_samples", "design_hash"):
        if old.get(key) != manifest[key]:
            diffs.append(f"{key} {old.get(key)!r} (this run: {manifest[key]!r})")
    a, b = old.get("study", {}), manifest["study"]
    for key in sorted(set(a) | set(b)):
        if key not in ("name", "description") and a.get(key) != b.get(key):
            diffs.append(f"study {key} {a.get(key)!r} (this run: {b.get(key)!r})")
    if diffs:
        raise ValueError(f"{out} holds another study: {'; '.join(diffs)}; rerun with the "
                         f"same study or use a new --out folder")


def _finished_samples(paths) -> dict:
    """Sample index -> batch file, of the readable batch files (an unreadable one, as a
    file cut by a full disk, counts as not done and is recomputed)."""
    done = {}
    for p in paths:
        try:
            with xr.open_dataset(p) as d:
                idx = d["sample"].values.astype(int)
        except Exception:  # noqa: BLE001 - any unreadable file is simply not done
            continue
        for i in idx:
            done.setdefault(int(i), p)
    return done


def run_study(spec: StudySpec, out_dir, *, preset: str | None = None, device: str | None = None,
              scheduler=None, limit: int | None = None, batch_size: int | None = None,
              progress: bool = True) -> Path:
    """Run ``spec`` into ``out_dir`` (resuming whatever is already there) and write
    ``results.nc``; returns its path.  ``scheduler``: a ``dask.distributed`` address, a
    ``Client`` or a cluster object (then each batch is a task).

    The folder records what it holds (``run.json``: the study, the preset, a hash of
    the design's samples and seeds, the code version); a rerun of another study into it
    is refused, naming what differs.  Finished samples are kept by index, so a rerun
    with another ``batch_size`` or ``limit`` computes only the samples not yet done.
    ``results.nc`` holds every sample of the design, with status ``not run`` for those
    beyond ``limit``.  Without ``batch_size``, a batch is 16 samples on a CPU; on one GPU
    in this process the first batch is :data:`PROBE_SAMPLES` and its memory peak sets
    the others' size (:func:`memory_batch_size`: 60 % of the card, at most 1024)."""
    out = Path(out_dir)
    preset = preset or spec.preset
    check_study(spec, preset, limit=limit, batch_size=batch_size)
    if device != PER_WORKER_GPU:
        resolve_device(device)
    size = int(default_batch_size(device) if batch_size is None else batch_size)
    # one GPU in this process, no size given: a small first batch, then batches that
    # fill the card's memory (measured by that first batch)
    probe = (batch_size is None and scheduler is None and device != PER_WORKER_GPU
             and resolve_device(device).is_cuda)
    X_all, names, seeds_all = sample_table(spec)
    manifest = _manifest(spec, preset, X_all, names, seeds_all)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    if out.is_dir():
        _check_manifest(out, manifest, _design_hash(X_all, names, seeds_all, digits=None))
    n = len(X_all) if limit is None else min(int(limit), len(X_all))
    (out / "batches").mkdir(parents=True, exist_ok=True)
    if not (out / MANIFEST).exists():
        (out / MANIFEST).write_text(json.dumps(manifest, indent=1))
    (out / "study.toml").write_text(spec.to_toml())
    done = _finished_samples(sorted((out / "batches").glob("*.nc")))
    missing = [i for i in range(n) if i not in done]
    if probe and len(missing) > PROBE_SAMPLES:
        chunks = [missing[:PROBE_SAMPLES], missing[PROBE_SAMPLES:]]  # the rest: re-cut
    else:
        chunks = [missing[k:k + size] for k in range(0, len(missing), size)]
        probe = False
    conditions = dict(spec.conditions)

    def args_of(chunk):
        idx = np.asarray(chunk)
        return (spec.twin, preset, idx, X_all[idx], names, seeds_all[idx], conditions, device)

    def path_of(chunk):
        return out / "batches" / f"b{chunk[0]:06d}-{chunk[-1]:06d}.nc"

    t0 = time.perf_counter()
    bar = _progress(n, n - len(missing), progress)
    def keep(ds, chunk):
        _write_atomic(ds, path_of(chunk))
        done.update((i, path_of(chunk)) for i in chunk)
        bar.update(ds.sizes["sample"])

    try:
        if scheduler is None:
            if probe:
                first = run_batch(*args_of(chunks[0]))
                keep(first, chunks[0])
                import warp as wp

                card = wp.get_device(resolve_device(device)).total_memory
                peak = first.attrs.get("peak_memory_bytes")
                if peak:
                    size = memory_batch_size(len(chunks[0]), int(peak), int(card))
                if progress:
                    print(f"batches of {size} samples: the first batch of {len(chunks[0])} "
                          f"peaked at {peak} bytes of the card's {card}", file=sys.stderr)
                rest = chunks[1]
                chunks = [rest[k:k + size] for k in range(0, len(rest), size)]
            for chunk in chunks:
                keep(run_batch(*args_of(chunk)), chunk)
        else:
            from dask.distributed import Client, as_completed

            client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
            futures = {client.submit(run_batch, *args_of(c), pure=False): c for c in chunks}
            try:
                for fut in as_completed(futures):
                    keep(fut.result(), futures[fut])
            finally:
                if client is not scheduler:
                    client.close()
    except KeyboardInterrupt:
        # every finished batch is already on disk; results.nc says which samples ran
        bar.close()
        merge_batches(spec, out, preset, X_all, names, seeds_all,
                      time.perf_counter() - t0, done)
        raise KeyboardInterrupt(f"{len(done)} of {len(X_all)} samples are kept in {out} "
                                f"(results.nc marks the others 'not run'); the same command "
                                f"again resumes") from None
    bar.close()
    return merge_batches(spec, out, preset, X_all, names, seeds_all,
                         time.perf_counter() - t0, done)


def merge_batches(spec: StudySpec, out: Path, preset: str, X, names, seeds,
                  wall_s: float, done: dict | None = None) -> Path:
    """``results.nc``: every sample of the design (rows of ``X``), those of the batch
    files (``done``: sample index -> batch file; None: read the folder) with their
    values and status, the others with status ``not run``."""
    if done is None:
        done = _finished_samples(sorted((out / "batches").glob("*.nc")))
    parts = []
    devices = set()
    total = 0.0
    for p in sorted(set(done.values())):
        with xr.open_dataset(p) as d:
            keep = [int(i) for i in d["sample"].values if done[int(i)] == p]
            parts.append(d.sel(sample=keep).load())
            devices.add(d.attrs.get("device", "unknown"))
            total += float(d.attrs.get("wall_time_s", 0.0))
    n = len(X)
    if parts:
        ds = xr.concat(parts, dim="sample", data_vars="all", coords="minimal", join="outer",
                       combine_attrs="override")
        ds = ds.sortby("sample")
    else:
        ds = xr.Dataset(coords={"sample": np.zeros(0, np.int64)})
    ds.attrs = {}
    ds = ds.reindex(sample=np.arange(n, dtype=np.int64))
    ran = np.isin(np.arange(n), list(done))
    for k in ("status", "message"):
        vals = ds[k].values if k in ds else np.full(n, "", dtype=object)
        vals = np.array([str(v) if r else ("not run" if k == "status" else "")
                         for v, r in zip(vals, ran)], dtype=object)
        ds[k] = (("sample",), vals.astype(str), ds[k].attrs if k in ds else {})
    if "n_particles" in ds:
        ds["n_particles"] = ds["n_particles"].fillna(-1).astype(np.int64)
    ds = ds.assign_coords(seed=("sample", np.asarray(seeds, np.int64)),
                          **{name: ("sample", np.asarray(X[:, k], float))
                             for k, name in enumerate(names)})
    for name in names:
        ds[name].attrs.update(_parameter_attrs(spec, name))
    ds.attrs.update(provenance(spec, preset, ", ".join(sorted(devices)), total))
    ds.attrs["wall_time_this_run_s"] = float(wall_s)
    ds.attrs["n_not_run"] = int(n - ran.sum())
    path = out / "results.nc"
    _write_atomic(ds, path)
    return path


def _parameter_attrs(spec: StudySpec, name: str) -> dict:
    p = next(q for q in spec.parameters if q.name == name)
    return {"units": p.units, "long_name": p.long_name}


class _NoBar:
    def update(self, k):
        pass

    def close(self):
        pass


def _progress(total: int, done: int, enabled: bool):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="sample", desc="study", smoothing=0.1,
                disable=None)   # a terminal only: no bar frames in logs and pipes
