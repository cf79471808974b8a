"""The ``demwarp`` command line.

    demwarp validate [--json] [--quick] [--no-liggghts]
    demwarp models [--json]           (the contact sub-models by family)
    demwarp parameters [--json]       (the parameter catalogue)
    demwarp demo [--particles N] [--device D] [--out DIR]
    demwarp twin NAME [options]       (NAME: a twin of the registry ``twins.TWINS``)
    demwarp study run NAME|FILE [--twin T] [--preset P] [--out DIR] [--scheduler ADDR]
                                [--workers N] [--gpus N] [--limit N] [--device D]
                                [--batch-size B]
    demwarp study anova TABLE.csv [--factor NAME=LOW,HIGH ...] [--response NAME ...]
                        [--model linear|2fi|quadratic] [--reduce ALPHA] [--json] [--out DIR]
    demwarp study optimise DIR|TABLE.csv --target MEASURE=VALUE[:WEIGHT] ...
                           [--factor NAME=LOW,HIGH ...] [--confirm N]
    demwarp study analyze DIR
    demwarp study report DIR
    demwarp calibrate MEASURED [--twin T] [--preset P] [--free ...] [--out DIR] [--json]
    demwarp diagnose MEASURED [--preset P] [--holdout COND=V ...] [--out DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

from twins import common


def _validate(args) -> int:
    from twins.validation import run_cases

    bar = None if args.quiet else _bar("validate", "group")

    def progress(done, total, label):
        if bar is not None:
            bar.total = total
            bar.set_postfix_str(label)
            bar.n = done
            bar.refresh()

    try:
        rows = run_cases(include_liggghts=not args.no_liggghts, quick=args.quick,
                         device=args.device, precision=args.precision, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            mark = "ok  " if r["passed"] else "FAIL"
            kind = "abs" if r["tolerance_kind"] == "absolute" else "rel"
            print(f"{mark} {r['case']}\n     measured {r['measured']:.6g}, expected "
                  f"{r['expected']:.6g} ({r['source']}), tolerance {r['tolerance']:g} {kind}\n"
                  f"     inputs {r['inputs']}")
        print(f"{sum(r['passed'] for r in rows)} passed, "
              f"{sum(not r['passed'] for r in rows)} failed")
    return 0 if all(r["passed"] for r in rows) else 1


def _bar(what: str, unit: str):
    """A progress bar on stderr (tqdm; on a terminal only), cleared when it closes."""
    from tqdm import tqdm

    return tqdm(total=None, desc=what, unit=unit, leave=False, file=sys.stderr, disable=None)


def _models(args) -> int:
    """The contact sub-models by family, with their parameters."""
    from demwarp import contact

    table = contact.describe()
    if args.json:
        print(json.dumps(table))
        return 0
    base = contact.base_model()
    for family, models in table["families"].items():
        print(f"{family}  ({contact.SIGNATURES[family]})")
        for name, m in models.items():
            mark = " (base)" if name == base[family] else ""
            print(f"  {name}{mark}: {m['summary']}")
            for q in m["parameters"]:
                lo, hi = q["range"]
                rng = f"[{lo:g}, {'inf' if hi is None else f'{hi:g}'}]"
                null = "" if q["null"] is None else f", null {q['null']:g}"
                print(f"      {q['name']} [{q['unit']}] {rng}{null}: {q['meaning']}")
            extra = [f"history {m['history']}"] if m["history"] else []
            if m["reach"]:
                extra.append(f"reach {m['reach']} x R*")
            extra.append(f"at a wall: {m['at_wall']}")
            print(f"      ({'; '.join(extra)})")
    return 0


def _parameters(args) -> int:
    """The parameter catalogue."""
    from twins.common import PARAMETERS, parameter_table

    if args.json:
        print(json.dumps({"parameters": [dict(p.as_dict(), kind=p.kind, default=p.default,
                                              search=list(p.search), low_open=p.low_open)
                                         for p in PARAMETERS.values()]}))
    else:
        print(parameter_table())
    return 0


def _demo(args) -> int:
    """Pour and settle a bed in a 20 mm tube; print what happened; optional VTK."""
    from pathlib import Path

    import math

    from demwarp import io
    from demwarp.materials import PARAMETERS
    from twins.liggghts import bed_height, coordination_number
    from twins.validation import poured_bed

    if args.particles < 1:
        raise ValueError(f"--particles must be >= 1, got {args.particles}")
    if not (math.isfinite(args.settle) and args.settle > 0):
        raise ValueError(f"--settle must be > 0 s, got {args.settle}")
    PARAMETERS["ced"].check(args.ced)
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise ValueError(f"--out {args.out} is a file, not a folder")
    t0 = time.perf_counter()
    _, r, sim = poured_bed(args.particles, args.seed, args.ced, args.settle, device=args.device)
    x = sim.positions()
    print(f"poured {args.particles} spheres (1.0-1.2 mm) into a 20 mm tube on {sim.device}, "
          f"settled {sim.time:.3f} s simulated in {time.perf_counter() - t0:.1f} s wall "
          f"({sim.steps} steps of {sim.dt:.2g} s)")
    print(f"bed height {bed_height(x, r) * 1e3:.2f} mm, coordination number "
          f"{coordination_number(x, r):.2f}, kinetic energy {sim.kinetic_energy()[0]:.3g} J")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        print("snapshot:", io.write_snapshot(out / "bed.vtu", io.snapshot(sim)))
        print("walls:", io.write_walls(out / "bed_walls.vtu", sim.control.world_walls[0],
                                       extent=0.03))
    return 0


def _twin(argv) -> int:
    if not argv:
        print("usage: demwarp twin NAME [options]", file=sys.stderr)
        return 2
    from twins import TWINS

    name = argv[0]
    if name in ("-h", "--help"):
        print("usage: demwarp twin NAME [options]; NAME is one of " + ", ".join(TWINS)
              + " (demwarp twin NAME --help for its options)")
        return 0
    if name not in TWINS:
        print(f"demwarp twin: unknown twin {name!r}; the twins are {', '.join(TWINS)}",
              file=sys.stderr)
        return 2
    return int(TWINS[name].cli(argv[1:]) or 0)


QUICK_SAMPLES = 320


def study_specs(name: str, twin: str | None, preset: str | None) -> dict:
    """The specs a ``study run`` argument names, keyed by twin: a TOML file, a built-in
    (``jenkins2024``, ``jenkins2024-sobol``, ``jenkins2024-lhs``: every twin unless
    ``--twin``), or ``quick`` (the main job: the GranuHeap twin at the ``micro`` preset, a
    Sobol design of 320 samples over the Table 2 ranges)."""
    from pathlib import Path

    from . import designs

    if Path(name).suffix == ".toml" or Path(name).exists():
        if not Path(name).is_file():
            raise ValueError(f"study file {name} not found")
        spec = designs.StudySpec.from_toml(name)
        return {spec.twin: spec}
    known = ("jenkins2024", "jenkins2024-sobol", "jenkins2024-lhs", "quick")
    if name not in known:
        raise ValueError(f"unknown study {name!r}: give a built-in ({', '.join(known)}) or a "
                         f"study TOML file")
    if name == "quick":
        base = designs.jenkins2024(twin or "heap", preset or "micro")
        return {base.twin: designs.space_filling_companion(base, "sobol", n=QUICK_SAMPLES)}
    twins = [twin] if twin else list(designs.JENKINS2024_TWINS)
    return {t: designs.builtin_spec(name, t, preset or "paper") for t in twins}


def default_run_folder(name: str):
    """``runs/NAME`` for a built-in study; for a study file, ``runs/`` and the file's name
    without ``.toml``, wherever the file lies (``some/x.toml`` and ``/abs/x.toml`` both
    run into ``runs/x``)."""
    from pathlib import Path

    named = Path(name)
    return Path("runs") / (named.stem if named.suffix == ".toml" else name)


def _study_run(args) -> int:
    """``demwarp study run``: every study is checked (twin, preset, parameters, the run
    folder) before any cluster starts or anything runs."""
    from pathlib import Path

    from .runner import check_study, run_study

    specs = study_specs(args.name, args.twin, args.preset)
    out = Path(args.out) if args.out else default_run_folder(args.name)
    for spec in specs.values():
        check_study(spec, args.preset or spec.preset, limit=args.limit,
                    batch_size=args.batch_size)
    with _children_ignore_interrupts():
        scheduler, cluster, device = _scheduler(args, args.scheduler, args.device)
    try:
        for twin, spec in specs.items():
            folder = out if len(specs) == 1 else out / twin
            path = run_study(spec, folder, preset=args.preset, device=device,
                             scheduler=scheduler, limit=args.limit,
                             batch_size=args.batch_size, progress=not args.no_progress)
            print(f"{spec.name}: {path}")
    finally:
        if cluster is not None:
            _quiet_close(scheduler, cluster)
    return 0


class _children_ignore_interrupts:
    """While a local cluster starts, SIGINT is ignored, so that its worker processes
    inherit that (Python keeps an ignored SIGINT ignored) and a Ctrl-C reaches only
    this process, which stops the study in one line instead of every worker printing
    its traceback."""

    def __enter__(self):
        import signal

        self.previous = signal.signal(signal.SIGINT, signal.SIG_IGN)

    def __exit__(self, *exc):
        import signal

        signal.signal(signal.SIGINT, self.previous)


def _quiet_close(client, cluster):
    """Close a Dask client and cluster without its shutdown chatter on stderr."""
    import logging

    for name in ("distributed", "tornado"):
        logging.getLogger(name).setLevel(logging.CRITICAL)
    client.close()
    cluster.close()


def _scheduler(args, scheduler, device):
    """The Dask client (and the cluster it owns) ``study run``'s options ask for."""
    cluster = None
    if args.slurm and not scheduler:
        from dask.distributed import Client

        from .runner import slurm_gpu_cluster

        cluster = slurm_gpu_cluster(args.slurm, walltime=args.walltime,
                                    directives=args.slurm_directive)
        scheduler = Client(cluster)
        device = device or "cuda"
    elif args.gpus is not None and not scheduler:
        from dask.distributed import Client

        from .runner import PER_WORKER_GPU, local_gpu_cluster

        cluster = local_gpu_cluster(args.gpus or None)
        scheduler = Client(cluster)
        device = PER_WORKER_GPU
    elif args.workers and not scheduler:
        from dask.distributed import Client, LocalCluster

        # ":0": a free port for the scheduler's HTTP server, so that another cluster on
        # this machine (holding 8787) costs no warning
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1,
                               processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
        scheduler = Client(cluster)
    if cluster is not None:
        # an interrupt can land in the client's event loop while distributed cancels its
        # own call, and tornado then logs that internal error as a traceback: the
        # interrupt's one line is what the user needs (a batch's own failure still
        # comes back as its future's exception)
        logging.getLogger("tornado.application").setLevel(logging.CRITICAL)
    return scheduler, cluster, device


def _fitted_responses(source, factors, responses, model, reduce):
    """Fitted response surfaces of a CSV run table or a study folder."""
    from pathlib import Path

    from . import response_surface as rs

    if Path(source).is_dir():
        if factors:
            raise ValueError("--factor is for CSV run tables: a study folder has its coding")
        _, names, low, high, table = rs.run_table_from_study(source, responses)
    else:
        coded, names, low, high, ys = rs.read_run_table(source, factors, responses)
        table = {name: (coded, y) for name, y in ys.items()}
    fits = []
    for name, (coded, y) in table.items():
        fit = rs.fit_response(coded, y, names, model=model, low=low, high=high, response=name)
        fits.append(fit if reduce is None else rs.reduce_model(fit, reduce))
    return fits


def _study_optimise(args) -> int:
    """``demwarp study optimise DIR|TABLE.csv --target MEASURE=VALUE[:WEIGHT] ...
    [--factor NAME=LOW,HIGH ...] [--confirm N]``."""
    from pathlib import Path

    import numpy as np

    from . import response_surface as rs
    from .designs import StudySpec

    targets, weights = {}, {}
    for item in args.target:
        name, sep, rest = item.partition("=")
        value, _, weight = rest.partition(":")
        try:
            targets[name] = float(value)
            weights[name] = float(weight) if weight else 1.0
        except ValueError:
            raise ValueError(f"--target {item!r}: write MEASURE=VALUE or MEASURE=VALUE:WEIGHT") \
                from None
        if not sep:
            raise ValueError(f"--target {item!r}: write MEASURE=VALUE or MEASURE=VALUE:WEIGHT")
    if not targets:
        raise ValueError("give at least one --target MEASURE=VALUE")
    if args.confirm is not None and args.confirm < 1:
        raise ValueError(f"--confirm must be >= 1, got {args.confirm}")
    if args.confirm and not Path(args.dir).is_dir():
        raise ValueError(f"--confirm needs a study folder, not the run table {args.dir}")
    fits = {f.response: f for f in _fitted_responses(args.dir, _factor_codings(args.factor),
                                                     list(targets), args.model, args.reduce)}
    solutions = rs.optimise(fits, targets, weights, n_solutions=args.solutions)
    result = {"targets": targets, "weights": weights,
              "solutions": [{k: (v.tolist() if hasattr(v, "tolist") else v)
                             for k, v in s.items()} for s in solutions]}
    if args.confirm:
        from twins import get_twin

        spec = StudySpec.from_toml(Path(args.dir) / "study.toml")
        twin = get_twin(spec.twin)
        # the held parameters (lo == hi) at their values, as in the study's runs
        best = {**{p.name: p.bounds[0] for p in spec.parameters if p.is_fixed},
                **solutions[0]["actual"]}
        seeds = list(range(args.confirm))
        records = twin.run_batch([best] * len(seeds), conditions=dict(spec.conditions) or None,
                                 preset=args.preset or spec.preset, seeds=seeds,
                                 device=args.device)
        confirm = {}
        for name, target in targets.items():
            measure, _, cond = name.partition("@")
            index = 0
            if cond:
                dim, value = cond.split("=")
                index = [float(c) for c in spec.conditions[dim]].index(float(value))
            values = np.array([float("nan") if twin.values(r, measure)[index] is None
                               else twin.values(r, measure)[index] for r in records])
            mean = float(np.nanmean(values))
            confirm[name] = {"values": values.tolist(), "mean": mean,
                             "std": float(np.nanstd(values, ddof=1)) if len(values) > 1 else 0.0,
                             "relative_error_percent": 100 * abs(mean - target) / abs(target)}
        result["confirmation"] = {"parameters": best, "seeds": seeds, "measures": confirm}
    if args.json:
        print(json.dumps(result))
        return 0
    for k, s in enumerate(solutions, 1):
        setting = ", ".join(f"{n} {v:.4g}" for n, v in s["actual"].items())
        pred = ", ".join(f"{n} {v:.4g} ({s['relative_error_percent'][n]:.2f} %)"
                         for n, v in s["predicted"].items())
        print(f"solution {k}: {setting}; predicted {pred}")
    if args.confirm:
        for name, c in result["confirmation"]["measures"].items():
            print(f"confirmation of solution 1 ({args.confirm} seeds): {name} {c['mean']:.4g} "
                  f"+- {c['std']:.2g}, relative error {c['relative_error_percent']:.2f} %")
    return 0


def _factor_codings(items) -> dict:
    """``--factor NAME=LOW,HIGH`` items as name -> (low, high)."""
    factors = {}
    for item in items:
        name, sep, values = item.partition("=")
        parts = values.split(",")
        if not sep or len(parts) != 2:
            raise ValueError(f"--factor {item!r}: write NAME=LOW,HIGH, e.g. mu_r=0,0.1")
        try:
            factors[name.strip()] = (float(parts[0]), float(parts[1]))
        except ValueError:
            raise ValueError(f"--factor {item!r}: LOW and HIGH must be numbers") from None
    return factors


def _study_anova(args) -> int:
    from . import response_surface as rs

    factors = _factor_codings(args.factor)
    if args.reduce is not None and not 0 < args.reduce < 1:
        raise ValueError(f"--reduce must lie in (0, 1), got {args.reduce}")
    if _is_screen(args.source):
        return _screening(args)
    fits = _fitted_responses(args.source, factors, args.response, args.model, args.reduce)
    if args.out:
        rs.write_anova(fits, args.out)
    if args.json:
        print(json.dumps({"responses": {f.response: f.to_json() for f in fits}}))
    else:
        print("\n".join(rs.anova_table_markdown(f) for f in fits))
    return 0


def _is_screen(source) -> bool:
    """Whether ``source`` is a study folder of a two-level screening design."""
    from pathlib import Path

    from .designs import StudySpec

    toml = Path(source) / "study.toml"
    return toml.exists() and StudySpec.from_toml(toml).design in ("plackett_burman",
                                                                  "two_level_factorial")


def _screening(args) -> int:
    """``study anova`` of a screen: main effects, F and p (dummy columns and replicated
    centre points as the error), in Pareto order, with a Pareto chart under --out."""
    from pathlib import Path

    from . import response_surface as rs

    effects = rs.screening_from_study(args.source, args.response or None)
    if args.out:
        out = Path(args.out)
        (out / "figures").mkdir(parents=True, exist_ok=True)
        text = ["# Screening: main effects", ""]
        for name, eff in effects.items():
            fig = rs.pareto_figure(name, eff, out / "figures" / f"{name}_pareto.png")
            text += [rs.screening_markdown(name, eff), f"![pareto](figures/{fig.name})", ""]
        (out / "report.md").write_text("\n".join(text))
    if args.json:
        print(json.dumps({"screening": effects}))
    else:
        print("\n".join(rs.screening_markdown(n, e) for n, e in effects.items()))
    return 0


def _study_path(args) -> int:
    """``demwarp study path SCREEN_DIR``: the steepest-ascent path of the first-order fit
    of a screen's response, as a study file (its centre first), for ``study run``."""
    from pathlib import Path

    from . import response_surface as rs
    from .designs import StudySpec

    # the run table refuses a folder without study.toml and results.nc
    spec, names, low, high, table = rs.run_table_from_study(args.dir, [args.response])
    coded, y = table[args.response]
    fit = rs.fit_response(coded, y, names, model="linear", low=low, high=high,
                          response=args.response)
    keep = list(args.factor) or names
    unknown = [n for n in keep if n not in names]
    if unknown:
        raise ValueError(f"--factor {unknown[0]!r} is not a factor of {args.dir}; factors: "
                         f"{', '.join(names)}")
    path = rs.steepest_ascent(fit, args.step_factor, args.step, args.steps,
                              maximise=not args.descend)
    direction = [float(path.coded[1, names.index(n)] / args.step) if n in keep else 0.0
                 for n in names]
    data = spec.to_dict()
    data["name"] = args.name or f"{spec.name}-path"
    data["design"] = {"kind": "steepest_ascent", "seed": 0, "direction": direction,
                      "step": float(args.step), "steps": int(args.steps)}
    out = StudySpec.from_dict(data)
    out.sample()                         # the path's values are checked here
    Path(args.out).write_text(out.to_toml())
    X, _ = out.sample()
    print(f"steepest {'descent' if args.descend else 'ascent'} of {args.response} along "
          f"{args.step_factor} (first-order fit R^2 {fit.stats['r2']:.3f}); {len(X)} runs "
          f"written to {args.out}:")
    for k, row in enumerate(X):
        print(f"  step {k}: " + ", ".join(f"{n} {v:.4g}" for n, v in zip(names, row)))
    return 0


def _study(argv) -> int:
    from pathlib import Path

    from twins import TWINS

    p = common.OneLineParser(prog="demwarp study")
    sub = p.add_subparsers(dest="action", required=True)
    r = sub.add_parser("run", help="run a study (resumes whatever the folder holds)")
    r.add_argument("name", help="a built-in study (jenkins2024, jenkins2024-sobol, "
                                "jenkins2024-lhs, quick) or a study TOML file")
    r.add_argument("--twin", choices=list(TWINS), default=None,
                   help="run only this twin's study of a built-in study (default: every twin)")
    r.add_argument("--preset", default=None,
                   help="the twins' fidelity preset (default: the study's own)")
    r.add_argument("--out", default=None, help="run folder (default runs/NAME, for a study "
                                                "file runs/ and its name without .toml)")
    r.add_argument("--scheduler", default=None, help="dask.distributed scheduler address")
    r.add_argument("--workers", type=int, default=None,
                   help="run on a local Dask cluster of this many single-threaded worker "
                        "processes (Warp runs each CPU kernel on one core)")
    r.add_argument("--gpus", type=int, default=None,
                   help="run on a local Dask cluster of one worker per GPU (this many; 0: "
                        "every GPU Warp sees), worker i on cuda:i")
    r.add_argument("--slurm", type=int, default=None, metavar="JOBS",
                   help="submit JOBS SLURM jobs of one GPU each (dask-jobqueue) and run on them")
    r.add_argument("--slurm-directive", action="append", default=[], metavar="OPTION",
                   help="an extra #SBATCH option for --slurm, e.g. --partition=gpu (repeatable)")
    r.add_argument("--walltime", default="04:00:00", help="each SLURM job's time limit")
    r.add_argument("--limit", type=int, default=None, help="run only the first N samples")
    r.add_argument("--device", default=None,
                   help="Warp device, e.g. cpu or cuda:0 (default: Warp's default)")
    r.add_argument("--batch-size", type=int, default=None, help="samples per simulation")
    r.add_argument("--no-progress", "--quiet", action="store_true",
                   help="no progress bar on stderr")
    for action, text in (("analyze", "RS-HDMR first-order sensitivity indices of a study "
                                      "folder: DIR/sensitivity.nc"),
                         ("report", "figures and a Markdown report of a study folder: "
                                    "DIR/report.md and DIR/figures/")):
        a = sub.add_parser(action, help=text, description=text)
        a.add_argument("dir", help="the study's run folder (holding results.nc)")
    an = sub.add_parser("anova", help="response-surface ANOVA of a study folder or a CSV run "
                                      "table (Design-Expert conventions); main effects of a "
                                      "screen")
    an.add_argument("source", help="a study folder of a response-surface design, or a CSV "
                                   "run table (one column per factor and per response)")
    an.add_argument("--factor", action="append", default=[], metavar="NAME=LOW,HIGH",
                    help="a factor column and the actual values coded -1 and +1 (repeatable); "
                         "without any, the non-response columns are coded factors")
    an.add_argument("--response", action="append", default=[], metavar="NAME",
                    help="a response column (repeatable; default: every non-factor column)")
    an.add_argument("--model", default="quadratic", choices=["linear", "2fi", "quadratic"])
    an.add_argument("--reduce", type=float, default=None, metavar="ALPHA",
                    help="hierarchical backward elimination of terms with p > ALPHA")
    an.add_argument("--json", action="store_true")
    an.add_argument("--out", default=None, help="write anova.nc, report.md and figures/ here")
    pa_ = sub.add_parser("path", help="the steepest-ascent path of a screen's first-order fit, "
                                      "written as a study file")
    pa_.add_argument("dir", help="a study folder of a screening (or any response-surface) design")
    pa_.add_argument("--response", required=True, help="the response to climb")
    pa_.add_argument("--step-factor", required=True,
                     help="the factor whose coded step is --step (the others move in proportion)")
    pa_.add_argument("--step", type=float, default=0.5, help="coded step of --step-factor")
    pa_.add_argument("--steps", type=int, default=6, help="runs on the path, the centre first")
    pa_.add_argument("--factor", action="append", default=[], metavar="NAME",
                     help="move only these factors (repeatable; default: all); the others "
                          "stay at their centre")
    pa_.add_argument("--descend", action="store_true", help="go down the response instead")
    pa_.add_argument("--name", default=None, help="the new study's name (default NAME-path)")
    pa_.add_argument("--out", required=True, help="the study file to write")
    op = sub.add_parser("optimise", help="factor settings nearest to target values on the "
                                         "fitted response surfaces of a study folder or "
                                         "a CSV run table")
    op.add_argument("dir", metavar="DIR|TABLE.csv")
    op.add_argument("--factor", action="append", default=[], metavar="NAME=LOW,HIGH",
                    help="for a CSV run table, as for anova")
    op.add_argument("--target", action="append", default=[], metavar="MEASURE=VALUE[:WEIGHT]")
    op.add_argument("--model", default="quadratic", choices=["linear", "2fi", "quadratic"])
    op.add_argument("--reduce", type=float, default=None, metavar="ALPHA")
    op.add_argument("--solutions", type=int, default=5)
    op.add_argument("--confirm", type=int, default=None, metavar="N",
                    help="simulate the best solution with N seeds and report the errors")
    op.add_argument("--preset", default=None, help="preset of the confirmation runs")
    op.add_argument("--device", default=None,
                    help="Warp device of the confirmation runs (default: Warp's default)")
    op.add_argument("--json", action="store_true")
    c = sub.add_parser("compare", help="first-order indices of a grid run against a "
                                       "space-filling run of the same ranges")
    c.add_argument("grid_dir")
    c.add_argument("space_dir")
    args = p.parse_args(argv)
    if args.action in ("anova", "optimise", "path"):
        try:
            return {"anova": _study_anova, "optimise": _study_optimise,
                    "path": _study_path}[args.action](args)
        except ValueError as e:
            _debug_raise()
            print(f"demwarp study {args.action}: {e}", file=sys.stderr)
            return 2
    if args.action == "compare":
        import xarray as xr

        from .sensitivity import compare_designs, format_comparison

        for d in (args.grid_dir, args.space_dir):
            if not (Path(d) / "sensitivity.nc").exists():
                print(f"demwarp study compare: {Path(d) / 'sensitivity.nc'} not found: run "
                      f"demwarp study analyze {d} first", file=sys.stderr)
                return 1
        a, b = (xr.open_dataset(Path(d) / "sensitivity.nc") for d in (args.grid_dir, args.space_dir))
        text = format_comparison(compare_designs(a, b))
        (Path(args.grid_dir) / "design_comparison.md").write_text(
            f"# RS-HDMR first-order indices: {args.grid_dir} (grid) against "
            f"{args.space_dir} (space-filling)\n\n{text}\n")
        print(text)
        return 0
    if args.action == "run":
        try:
            return _study_run(args)
        except ValueError as e:
            _debug_raise()
            print(f"demwarp study run: {e}", file=sys.stderr)
            return 2
    if args.action == "analyze":
        from .analysis import analyze_run

        try:
            path = analyze_run(args.dir)
        except ValueError as e:
            _debug_raise()
            print(f"demwarp study analyze: {e}", file=sys.stderr)
            return 1
        print(path)
        return 0
    from .report import write_report

    try:
        print(write_report(args.dir))
    except ValueError as e:
        _debug_raise()
        print(f"demwarp study report: {e}", file=sys.stderr)
        return 1
    return 0


def _discrepancy_parser(action: str) -> argparse.ArgumentParser:
    p = common.OneLineParser(prog=f"demwarp {action}")
    p.add_argument("measured", help="measured-data file (.csv, .toml or .nc; see "
                                    "studies/measured.py)")
    p.add_argument("--twin", action="append", choices=["drum", "flow", "heap"], default=None,
                   help="use only this instrument's observations (repeatable)")
    p.add_argument("--preset", default="micro",
                   help="twin preset, or INSTRUMENT=PRESET,... (default micro)")
    p.add_argument("--free", nargs="+", default=["restitution", "mu_s", "mu_r", "ced"],
                   help="base parameters to fit (the others stay at --fixed / defaults)")
    p.add_argument("--fixed", nargs="*", default=[], metavar="NAME=VALUE")
    p.add_argument("--series", default=None, help="use only this measurement series")
    p.add_argument("--n-design", type=int, default=None)
    p.add_argument("--n-rep", type=int, default=3, help="seeds of each confirming run")
    p.add_argument("--n-probe", type=int, default=2,
                   help="seeds of each candidate's probe run (diagnose)")
    p.add_argument("--device", default=None,
                   help="Warp device, e.g. cpu or cuda:0 (default: Warp's default)")
    p.add_argument("--out", default=None, help="output folder (default runs/ACTION-NAME); "
                                               "simulations are cached there")
    p.add_argument("--json", action="store_true")
    p.add_argument("--allow-psd-anywhere", action="store_true",
                   help="read a psd_csv that lies outside the data file's folder")
    if action == "diagnose":
        p.add_argument("--holdout", nargs="*", default=None, metavar="COND=VALUE",
                       help="held-out conditions, e.g. rpm=60 (default: the highest of "
                            "each instrument with 3 or more; 'none' for none)")
        p.add_argument("--suggest", action="store_true",
                       help="rank the measurements not yet made (other speeds, lift "
                            "speeds, orifices, other instruments) by how well each would "
                            "tell the top candidates and the base model apart")
        p.add_argument("--resolution", nargs="?", const="next", default=None,
                       metavar="INSTRUMENT=PRESET,...",
                       help="rerun the calibrated model at the next finer preset of each "
                            "instrument (or at these) and say whether the misfit is the "
                            "coarse model's")
        p.add_argument("--suggest-instruments", nargs="+", default=None, metavar="TWIN",
                       help="instruments whose measurements --suggest may propose "
                            "(default: those of the data)")
    return p


def _discrepancy(action: str, argv) -> int:
    from pathlib import Path

    import numpy as np

    from . import discrepancy
    from .measured import read_measured

    args = _discrepancy_parser(action).parse_args(argv)
    try:
        for name in ("n_rep", "n_probe"):
            if getattr(args, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got "
                                 f"{getattr(args, name)}")
        if args.n_design is not None and args.n_design < 1:
            raise ValueError(f"--n-design must be >= 1, got {args.n_design}")
        from demwarp.simulation import resolve_device

        resolve_device(args.device)          # before anything is simulated or written
        m = read_measured(args.measured, allow_outside=args.allow_psd_anywhere)
        if args.twin:
            m = m.select(np.isin(m.instrument, args.twin))
        if args.series is not None:
            m = m.select(m.series == args.series)
        if len(m) == 0:
            raise ValueError("no observations left after --twin/--series")
        preset = args.preset
        if "=" in preset:
            preset = _instrument_presets("--preset", preset)
        fixed = dict(discrepancy.DEFAULT_FIXED)
        for item in args.fixed:
            k, sep, v = item.partition("=")
            if not sep:
                raise ValueError(f"--fixed {item!r}: write NAME=VALUE, e.g. ced=5000")
            try:
                fixed[k] = float(v)
            except ValueError:
                raise ValueError(f"--fixed {item!r}: {v!r} is not a number") from None
        out = Path(args.out or Path("runs") / f"{action}-{Path(args.measured).stem}")
        log = (lambda msg: print(msg, file=sys.stderr, flush=True))
        fwd = discrepancy.TwinForward(m, preset, fixed=fixed, device=args.device, cache=out,
                            progress=log)
        if action == "calibrate":
            cal = discrepancy.calibrate(m, fwd, args.free, n_design=args.n_design, n_rep=args.n_rep,
                              progress=log)
            out.mkdir(parents=True, exist_ok=True)
            discrepancy.calibration_dataset(m, cal).to_netcdf(out / "calibration.nc")
            summary = discrepancy.calibration_summary(cal)
            summary["residuals"] = discrepancy.residual_table(m, cal)
            summary["structure"] = discrepancy.structure_tests(m, cal.residuals(m), cal.use)
            summary["series"] = discrepancy.series_consistency(m, cal)
            summary["series_overlap"] = discrepancy.series_discrepancy(m)
            (out / "calibration.json").write_text(json.dumps(summary, indent=1, default=float))
            if args.json:
                print(json.dumps(summary, default=float))
            else:
                print(f"chi2/dof {cal.chi2_per_dof:.2f} (p = {cal.p_value:.2g}); estimates:")
                for k, v, e in zip(cal.free, cal.estimate, cal.stderr):
                    print(f"  {k} = {v:.4g} +- {e:.2g} ({cal.determined[k]}ly determined)")
                for t in cal.tradeoffs:
                    print("  " + t["note"])
                for r in summary["residuals"]:
                    print(f"  {r['observation']}: measured {r['measured']:.4g}, simulated "
                          f"{r['simulated']:.4g}, residual {r['residual_sigma']:+.2f} sigma")
                for t in summary["structure"]:
                    print(f"  trend of {t['measure']} residuals along {t['condition']}"
                          f"{' [' + t['series'] + ']' if t['series'] else ''}: "
                          f"{t['slope_sigma_per_unit']:+.3g} sigma per unit, p = "
                          f"{t['p_value']:.2g}")
                for key in ("series_overlap", "series"):
                    if summary[key]:
                        print(summary[key]["verdict"])
                print(out / "calibration.nc")
            return 0
        held = None if args.holdout is None else discrepancy.parse_holdout(m, args.holdout)
        finer = None
        if args.resolution not in (None, "next"):
            finer = _instrument_presets("--resolution", args.resolution)
        options = None
        if args.suggest_instruments:
            options = discrepancy.measurement_options(m, args.suggest_instruments)
        result = discrepancy.diagnose(m, fwd, free=args.free, holdout=held, n_rep=args.n_rep,
                            n_probe=args.n_probe, n_design=args.n_design, progress=log)
        if args.resolution is not None:
            result["resolution"] = discrepancy.resolution_check(
                m, fwd, result, presets=finer, n_rep=args.n_rep, progress=log)
        if args.suggest:
            result["suggestions"] = discrepancy.suggest_measurements(
                m, fwd, result, options=options, n_seeds=args.n_probe, n_rep=args.n_rep,
                progress=log)
        paths = discrepancy.write_report(m, result, out)
    except ValueError as e:
        _debug_raise()
        print(f"demwarp {action}: {e}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(discrepancy.public(result), default=float))
    else:
        print(f"base chi2/dof {result['chi2_per_dof_base']:.2f} (p = "
              f"{result['p_value_base']:.2g}); {result['verdict']}; extended chi2/dof "
              f"{result['chi2_per_dof_extended']:.2f}; held-out error "
              f"{result['heldout_error_base']:.2f} -> {result['heldout_error_extended']:.2f} "
              "sigma")
        for note in discrepancy.effective_notes(result["effective"],
                                                result["base"]["parameters"]):
            print(note)
        if "resolution" in result:
            print(f"resolution: {result['resolution']['verdict']}")
        if "suggestions" in result:
            print(result["suggestions"]["verdict"])
        print(paths[-1])
    return 0


def _instrument_presets(flag: str, text: str) -> dict:
    """``drum=small,heap=tiny`` as a mapping, each name checked against the twin's presets."""
    from twins import TWINS

    out = {}
    for item in text.split(","):
        inst, sep, name = item.partition("=")
        if not sep or inst.strip() not in TWINS:
            raise ValueError(f"{flag} {item!r}: write INSTRUMENT=PRESET with INSTRUMENT one of "
                             f"{', '.join(TWINS)}, e.g. drum=small")
        TWINS[inst.strip()].get_preset(name.strip())      # an unknown preset: one line
        out[inst.strip()] = name.strip()
    return out


def _debug_raise():
    """Under ``--debug``, let the exception being handled through with its traceback."""
    if common.DEBUG:
        raise


def main(argv=None) -> int:
    """The ``demwarp`` command.  A user error prints one line naming the bad value and
    exits non-zero; a failed simulation names world, step and particle; an interrupt
    prints one line.  ``--debug`` (anywhere) shows the tracebacks instead."""
    argv = sys.argv[1:] if argv is None else list(argv)
    common.DEBUG = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    import demwarp
    from demwarp.simulation import SimulationError

    demwarp.init_warp()
    try:
        return _main(argv)
    except KeyboardInterrupt as e:
        if common.DEBUG:
            raise
        note = str(e) or "nothing was written that a rerun cannot redo"
        print(f"demwarp: interrupted; {note}", file=sys.stderr)
        return 130
    except SimulationError as e:
        if common.DEBUG:
            raise
        print(f"demwarp: simulation failed: {e}", file=sys.stderr)
        return 1
    except Exception as e:      # a bug: say so in one line, the traceback with --debug
        if common.DEBUG:
            raise
        print(f"demwarp: internal error, {type(e).__name__}: {e} (run again with --debug "
              f"for the traceback, and report it)", file=sys.stderr)
        return 1


def _main(argv) -> int:
    if argv[:1] == ["--version"]:
        import demwarp

        print(f"demwarp {demwarp.__version__}")
        return 0
    if argv and argv[0] == "twin":
        return _twin(argv[1:])
    if argv and argv[0] == "study":
        return _study(argv[1:])
    if argv and argv[0] in ("calibrate", "diagnose"):
        return _discrepancy(argv[0], argv[1:])
    p = common.OneLineParser(prog="demwarp", description="DEM in Warp with digital twins",
                             epilog="--version prints the version; --debug (with any "
                                    "command) shows tracebacks instead of one-line errors")
    sub = p.add_subparsers(dest="command", required=True)
    v = sub.add_parser("validate", help="run the validation cases against theory and LIGGGHTS")
    v.add_argument("--json", action="store_true", help="print the cases as one JSON list")
    v.add_argument("--quick", action="store_true", help="fewer cases, one LIGGGHTS bed")
    v.add_argument("--no-liggghts", action="store_true", help="skip the LIGGGHTS cases")
    v.add_argument("--device", default="cpu", help="Warp device of the cases (cpu, cuda)")
    v.add_argument("--precision", default="float32", choices=["float32", "float64"],
                   help="scalar precision of the cases (default %(default)s)")
    v.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    md = sub.add_parser("models", help="list the contact sub-models by family")
    md.add_argument("--json", action="store_true", help="print the registry as JSON")
    pa = sub.add_parser("parameters", help="the parameter catalogue (markdown table)")
    pa.add_argument("--json", action="store_true", help="print the catalogue as JSON")
    d = sub.add_parser("demo", help="pour and settle a bed of spheres")
    d.add_argument("--particles", type=int, default=2000, help="number of spheres")
    d.add_argument("--seed", type=int, default=1, help="fill seed")
    d.add_argument("--ced", type=float, default=0.0,
                   help="cohesive energy density [J m-3] (default 0)")
    d.add_argument("--settle", type=float, default=0.2, help="simulated seconds")
    d.add_argument("--device", default=None,
                   help="Warp device, e.g. cpu or cuda:0 (default: Warp's default)")
    d.add_argument("--out", default=None, help="write the settled bed (VTK) to this folder")
    sub.add_parser("twin", help="run a digital twin (demwarp twin NAME --help)")
    sub.add_parser("study", help="run, analyse and report a study (demwarp study --help)")
    sub.add_parser("calibrate", help="calibrate the base model to measured data")
    sub.add_parser("diagnose", help="calibrate, find what the model gets wrong, extend it")
    args = p.parse_args(argv)
    command = {"validate": _validate, "demo": _demo, "models": _models,
               "parameters": _parameters}[args.command]
    try:
        return command(args)
    except ValueError as e:
        _debug_raise()
        print(f"demwarp {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
