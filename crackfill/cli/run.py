"""``crackfill run`` (the whole job on the simulated station) and ``bench`` (speeds, and the
side-by-side comparison of methods)."""

from __future__ import annotations

import argparse

from crackfill.cli.args import seed_arg
from crackfill.errors import CrackfillError


def _run(args: argparse.Namespace) -> int:
    import time

    from crackfill.fileio import check_output_folder
    from crackfill.report.run_report import write_run
    from crackfill.station import load_station
    from crackfill.fillplan import parse_speed
    from crackfill.workflow import run_workflow

    start = time.perf_counter()
    speed = parse_speed(args.speed)
    check_output_folder(args.out)  # now, not after the whole job
    station = load_station(args.station, specimen=args.specimen)
    model = None
    if args.model:
        from crackfill.extrusion import ExtrusionModel

        model = ExtrusionModel.load(args.model)
    print(f"crackfill run: station {station.name} ({station.source}), specimen "
          f"{station.specimen.file.stem if station.specimen.file else 'inline'}, seed {args.seed}, "
          f"method {args.method}, speed "
          f"{speed if isinstance(speed, str) else f'{speed * 1e3:g} mm/s'}",
          flush=True)
    touch_up = args.touch_up if args.touch_up is not None else (
        1 if args.method == "crackfill" else 0)
    result = run_workflow(station, seed=args.seed, speed=speed, method=args.method,
                          model=model, touch_up=touch_up,
                          progress=lambda line: print(line, flush=True))
    written = write_run(result, args.out)
    summary = result.fill.summary()
    print(f"fill error eps: mean {summary['eps_mean']:.3f}, median {summary['eps_median']:.3f}, "
          f"std {summary['eps_std']:.3f}, signed mean {summary['eps_signed_mean']:+.3f} "
          f"({summary['n_points']} points)")
    truth = result.truth.summary()
    print(f"against the true crack: {truth['open_volume_fraction']:.1%} of the groove volume "
          f"left open, fill error every 1 mm mean {truth['eps_mean_dense']:.3f} (p95 "
          f"{truth['eps_p95_dense']:.3f}), {truth['length_found_fraction']:.1%} of its length "
          f"extruded along, spill {truth['spill_mm3']:.0f} mm^3")
    print(f"laser vs truth {result.localization['laser_vs_truth_rms_mm']:.3f} mm RMS, RGB-D vs "
          f"truth {result.localization['rgbd_vs_truth_rms_mm']:.2f} mm RMS")
    for r in result.rounds[1:]:
        d = r.summary()
        print(f"touch-up {r.index}: " + (
            f"{d['points_touched']} points in {d['strokes']} stroke(s), cycle {d['cycle_s']:.2f} s"
            f", {d['extruded_mm3']:.0f} mm^3; then eps {d['eps_mean']:.3f}, open "
            f"{d['open_volume_fraction']:.1%}, dense eps {d['eps_mean_dense']:.3f}"
            if r.ran else r.note))
    timing = result.timing
    touched = (f" with {timing['touch_up_s']:.2f} s of touch-up" if timing["touch_up_s"]
               else "")
    print(f"cycle {timing['cycle_s']:.2f} s{touched} (ideal {timing['ideal_cycle_s']:.2f} s), "
          f"pipeline {timing['pipeline_s']:.2f} s, total {time.perf_counter() - start:.1f} s")
    print(f"wrote {len(written)} files in {args.out}: report.html, report.json, preview.html "
          "(the program in 3D), fill.script, plan.json, waypoints.json, model.json and figures")
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.out is not None:
        return _bench_compare(args)
    if (args.specimens is not None or args.seeds is not None or args.methods is not None
            or args.jobs is not None):
        raise CrackfillError("--specimens, --seeds, --methods and --jobs belong to the method "
                             "comparison: add --out DIR")
    from crackfill.bench import BENCHES

    names = args.only or list(BENCHES)
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        raise CrackfillError(f"unknown bench {', '.join(unknown)}; choose from {', '.join(BENCHES)}")
    for name in names:
        what, run = BENCHES[name]
        print(f"{name:11s} {what}", flush=True)
        figures = run(args.quick)
        for key_, value in figures.items():
            text = f"{value:.4g}" if isinstance(value, float) else str(value)
            print(f"{'':11s} {key_} = {text}")
    return 0


def _bench_compare(args: argparse.Namespace) -> int:
    import json
    import time

    from crackfill.compare import (METHOD_GROUPS, check_methods, compare, default_jobs,
                                   specimen_files, table2, table3)
    from crackfill.fileio import check_output_folder, output_folder, write_atomic

    if args.only or args.quick:
        raise CrackfillError("--only and --quick belong to the speed benches: leave out --out")
    specimens = specimen_files(args.specimens)
    seeds = list(range(args.seeds if args.seeds is not None else 3))
    if not seeds:
        raise CrackfillError("--seeds must be 1 or more")
    out = check_output_folder(args.out)  # now, not after the comparison
    start = time.perf_counter()
    methods = args.methods or METHOD_GROUPS
    check_methods(methods)   # before anything is printed or run
    jobs = args.jobs or default_jobs()
    print(f"bench: {', '.join(methods)} on {len(specimens)} specimens x {len(seeds)} seeds "
          f"(station {args.station or 'default'}), {jobs} process{'es' if jobs > 1 else ''}",
          flush=True)
    bench = compare([str(p) for p in specimens], seeds, station=args.station,
                    methods=methods, jobs=jobs,
                    progress=lambda line: print(line, flush=True))
    with output_folder(out) as tmp:
        write_atomic(tmp / "bench.json", json.dumps(bench, indent=1) + "\n")
    path = out / "bench.json"
    print("\nTable 2 (fill error eps and cycle time, mean over seeds)\n" + table2(bench))
    print("\nTable 3 (RGB-D-only minus laser-refined, mean abs, mm)\n" + table3(bench))
    summary = bench["summary"]

    def ratio(value):
        return "n/a (a run failed)" if value is None else f"{value:.3f}"

    print(f"\neps_ratio_worst {ratio(summary['eps_ratio_worst'])}, cycle_ratio_worst "
          f"{ratio(summary['cycle_ratio_worst'])}, failed runs {summary['failed_runs']}, "
          f"skipped by a setting {summary['skipped_runs']}; "
          f"paper's own adaptive eps: 0.305")
    print(f"crackfill against the truth, worst specimen: open_volume_fraction "
          f"{ratio(summary['open_volume_fraction_worst'])}, eps_mean_dense "
          f"{ratio(summary['eps_mean_dense_worst'])}; its own re-scan: coverage "
          f"{ratio(summary['coverage_worst'])}")
    if summary["touch_up_open_volume_fraction_worst"] is not None:
        print(f"crackfill with one touch-up round, worst run: open_volume_fraction "
              f"{summary['touch_up_open_volume_fraction_worst']:.3f}, eps_mean_dense "
              f"{summary['touch_up_eps_mean_dense_worst']:.3f}, cycle / ideal "
              f"{summary['touch_up_cycle_over_ideal_worst']:.3f}")
    print(f"wrote {path} in {time.perf_counter() - start:.0f} s")
    return 0


def add_commands(sub) -> None:
    run = sub.add_parser(
        "run",
        help="the whole workflow on the embedded simulated station",
        description="Capture, detect, route, laser scan and refine, calibrate (or --model), "
        "plan, compile and check the URScript, interpret it, simulate the fill, re-scan and "
        "validate; then touch up what the re-scan still finds open (--touch-up rounds: "
        "re-scan, touch-up, re-scan); one progress line per stage with its time. Writes "
        "DIR/fill.script, plan.json, waypoints.json, model.json, touch_up_<n>.script and "
        "touch_up_<n>.plan.json of each touch-up, report.json (keys in the README), "
        "report.html and the figures.",
        epilog="examples:\n  crackfill run --out out/\n"
        "  crackfill run --specimen y_branch --seed 3 --out out_y/\n"
        "  crackfill run --speed 10 --out fixed10/        (fixed 10 mm/s, as the paper's Table 2)\n"
        "  crackfill run --method paper --out paper/      (the paper's method, for comparison)\n"
        "  crackfill run --touch-up 0 --out once/         (the fill alone, no touch-up)\n"
        "  crackfill run --touch-up 3 --out three/        (up to three touch-up rounds)",
    )
    run.add_argument("station", nargs="?", default=None,
                     help="station file or shipped name (default: the default station)")
    run.add_argument("--specimen", metavar="NAME", help="specimen file or shipped name")
    run.add_argument("--out", required=True, metavar="DIR", help="output folder")
    run.add_argument("--seed", type=seed_arg, default=0, help="simulator seed (default 0)")
    run.add_argument("--speed", default="adaptive", metavar="adaptive|N",
                     help="'adaptive' (default) or a fixed TCP speed in mm/s")
    run.add_argument("--method", default="crackfill", choices=("crackfill", "paper"),
                     help="crackfill's method (default) or the paper's, for comparison")
    run.add_argument("--model", metavar="MODEL.json",
                     help="extrusion model to use instead of calibrating first")
    run.add_argument("--touch-up", type=_rounds_arg, metavar="N", default=None,
                     help="touch-up rounds after the fill, at most (default 1 with crackfill's "
                     "method, 0 with the paper's; 0: none): each lays what the re-scan still "
                     "finds open beyond [plan] touch_up_tolerance")
    run.set_defaults(func=_run)

    bench = sub.add_parser(
        "bench",
        help="measure the speed of the parts that have a speed target",
        description="Without --out: time each part on this machine and print the figures "
        "(simulated camera frame, laser profile, deposition, kinematics, specimen mesh, plan, "
        "compile, URScript check, and crackfill run's pipeline per stage, best and median). "
        "With --out: run crackfill's method (without and with a touch-up round) and the "
        "paper's (its adaptive mode and fixed 6, 8, 10, 15, 20 mm/s) side by side on the same "
        "specimens, "
        "seeds and calibration, print Table 2- and Table 3-style tables and write "
        "DIR/bench.json (runs and summary: eps_ratio_worst, cycle_ratio_worst, and the "
        "truth's open_volume_fraction_worst, eps_mean_dense_worst; coverage_worst).",
        epilog="examples:\n  crackfill bench\n  crackfill bench --only camera laser --quick\n"
        "  crackfill bench --out bench/                     (all shipped specimens, 3 seeds)\n"
        "  crackfill bench --specimens my_specimens/ --seeds 5 --out bench/\n"
        "  crackfill bench --specimens stations/hard_cases --methods crackfill --out hard/\n"
        "  crackfill bench --specimens y_branch s_curve --seeds 1 --jobs 2 --out part/\n"
        "  crackfill bench --only pipeline                  (per stage, best and median)",
    )
    bench.add_argument("--only", nargs="+", metavar="NAME", help="run only these speed benches")
    bench.add_argument("--quick", action="store_true", help="fewer repeats")
    bench.add_argument("--out", metavar="DIR", help="run the method comparison into DIR")
    bench.add_argument("--specimens", nargs="+", metavar="NAME|FILE|DIR",
                       help="specimens of the comparison: shipped names, specimen files or "
                       "folders of them (default: every shipped specimen)")
    bench.add_argument("--seeds", type=int, metavar="N", help="seeds 0..N-1 (default 3)")
    bench.add_argument("--methods", nargs="+", metavar="GROUP",
                       help="methods of the comparison: crackfill (adaptive), touch-up "
                       "(crackfill's with one touch-up round), paper (its adaptive mode), "
                       "paper-fixed (6-20 mm/s); default all")
    bench.add_argument("--station", default=None,
                       help="station the specimens are put on (default: the default station)")
    bench.add_argument("--jobs", type=_jobs_arg, metavar="N",
                       help="processes the comparison runs in (default: one per CPU this "
                       "process may use); the results are the same for any N")
    bench.set_defaults(func=_bench)


def _rounds_arg(text: str) -> int:
    """``--touch-up``: a whole number of rounds, 0 or more."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: give a whole number of rounds, 0 or more")
    return value


def _jobs_arg(text: str) -> int:
    """``--jobs``: a whole number of processes, 1 or more."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give a whole number of processes, 1 or "
                                         "more")
    return value
