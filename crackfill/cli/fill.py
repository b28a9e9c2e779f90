"""``crackfill calibrate``, ``plan`` and ``compile``: from the extrusion calibration to a
checked URScript program."""

from __future__ import annotations

import argparse
import math

from crackfill.cli.args import file_station, seed_arg
from crackfill.errors import CrackfillError


def _speeds_mm_s(text: str) -> tuple[float, ...]:
    """``--speeds 6,8,10``: strip speeds in mm/s, returned in m/s."""
    speeds = []
    for part in text.split(","):
        try:
            value = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{part.strip()!r} is not a number: give speeds in mm/s, e.g. 6,8,10,15,20"
            ) from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"{part.strip()!r}: a speed must be positive (mm/s)")
        speeds.append(value * 1e-3)
    return tuple(speeds)


def _calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from crackfill import calibrate as cal
    from crackfill import strips
    from crackfill.fileio import (check_output_file, check_output_folder, ensure_dir,
                                  output_folder, write_atomic)
    from crackfill.report.figures import calibration_figure
    from crackfill.sim import calibration as sim_calibration
    from crackfill.station import load_station

    if args.emit_script:
        check_output_file(args.emit_script)
    if args.out is not None:
        check_output_folder(args.out)  # before the strips are printed and scanned
    station = load_station(args.station)
    if args.speeds is not None and not args.from_profiles:
        strips.check_speeds(station, args.speeds, source="--speeds")
    if args.emit_script:
        text = strips.strips_script(station, args.speeds)
        path = write_atomic(args.emit_script, text)
        n = len(args.speeds or station.calibration.speeds)
        print(f"wrote {path}: URScript printing {n} calibration strips (def calibration_strips)")
        if args.out is None:
            return 0
    if args.out is None:
        raise CrackfillError("give --out DIR for the model and Table 1 (or only --emit-script "
                             "FILE to write the robot program)")
    run = None
    if args.from_profiles:
        if args.speeds:
            raise CrackfillError("--speeds and --from-profiles: the speeds come from the file "
                                 "names (speed_<mm/s>.csv); leave --speeds out")
        named = " + ".join(args.from_profiles)
        print(f"crackfill calibrate: profiles from {named}", flush=True)
        measurements, rows = strips.rows_from_profiles(*args.from_profiles)
        for m in measurements:
            print(f"  {m.speed * 1e3:g} mm/s: {m.row.n} of {len(m.measurements)} profiles with a "
                  "bead", flush=True)
        result = cal.fit_models(rows, source=f"crackfill calibrate --from-profiles {named}")
    else:
        print(f"crackfill calibrate: simulated station {station.name}, seed {args.seed}",
              flush=True)
        run = sim_calibration.calibrate_on_sim(station, seed=args.seed, speeds=args.speeds,
                                   progress=lambda line: print(line, flush=True))
        result = run.fit
    model = result.chosen
    figure = calibration_figure(model, result.alternative,
                                title=f"extrusion calibration, {station.name}")
    print("\nTable 1: bead cross-section per speed")
    print(cal.table1_text(result.rows))
    print(f"\nmodel: {model.describe()}")
    if result.alternative is not None:
        print(f"other: {result.alternative.describe()}")
    print(f"chosen: {result.note}")
    print("residuals (measured - model):")
    print(cal.residuals_text(result))
    if run is not None and all(hasattr(e, "q_run") for e in run.executed):
        v_mid = 0.5 * (model.v_min + model.v_max)
        q_fit = float(model.flow(v_mid))
        q_run = sum(float(e.q_run) for e in run.executed) / len(run.executed)
        each = (" (the runs': " + ", ".join(f"{e.q_run * 1e9:.1f}" for e in run.executed) + ")"
                if len(run.executed) > 1 else "")
        print(f"flow: fitted {q_fit * 1e9:.1f} mm^3/s at {v_mid * 1e3:g} mm/s, simulated "
              f"{q_run * 1e9:.1f} mm^3/s{each} ({(q_fit / q_run - 1) * 100:+.2f} %)")
    out = Path(args.out)
    with output_folder(out) as tmp:  # all files or none
        model.save(tmp / "model.json")
        write_atomic(tmp / "table1.csv", cal.table1_csv(result.rows))
        write_atomic(tmp / "calibration.png", figure)
        written = ["model.json", "table1.csv", "calibration.png"]
        if run is not None:
            folder = ensure_dir(tmp / "profiles")
            for strip, profiles in zip(run.strips, run.profiles):
                write_atomic(folder / strips.speed_file_name(strip.speed),
                             strips.profiles_csv(profiles))
            written.append("profiles")
    print("wrote " + ", ".join(str(out / name) for name in written))
    return 0


def _plan(args: argparse.Namespace) -> int:
    from crackfill.extrusion import ExtrusionModel
    from crackfill.fillplan import describe, parse_speed
    from crackfill.plan import plan
    from crackfill.fileio import check_output_file
    from crackfill.refine import load_waypoints

    check_output_file(args.output)
    strokes, made_on = load_waypoints(args.waypoints)
    station = file_station(args.station, made_on, args.waypoints, made="measured on",
                            holds="points", verb="plan")
    model = ExtrusionModel.load(args.model)
    speed = parse_speed(args.speed)
    cracks = None
    if args.cracks is not None:
        try:
            cracks = [int(c) for c in args.cracks.split(",") if c.strip()]
        except ValueError:
            raise CrackfillError(f"--cracks {args.cracks!r}: give crack ids separated by commas "
                                 "(e.g. --cracks 1,3)") from None
    result = plan(strokes, model, station, speed=speed, cracks=cracks, overfill=args.overfill)
    path = result.save(args.output)
    print(describe(result))
    print(f"wrote {path}")
    return 0


def _touch_up(args: argparse.Namespace) -> int:
    from crackfill.extrusion import ExtrusionModel
    from crackfill.fileio import check_output_file, write_atomic
    from crackfill.fillplan import describe
    from crackfill.recorded import scan_pose_table
    from crackfill.refine import load_waypoints
    from crackfill.touchup import from_recorded, rescan_poses

    if (args.post_scans is None) == (args.scan_poses is None):
        raise CrackfillError("give POST_SCANS (the profiles recorded after the fill) with "
                             "--model and -o PLAN.json, or --scan-poses FILE (where to record "
                             "them)")
    if args.post_scans is not None and (args.model is None or args.output is None):
        raise CrackfillError("POST_SCANS needs --model MODEL.json and -o PLAN.json")
    check_output_file(args.scan_poses if args.scan_poses is not None else args.output)
    refined, made_on = load_waypoints(args.waypoints)
    station = file_station(args.station, made_on, args.waypoints, made="measured on",
                           holds="points", verb="touch up")
    if args.scan_poses is not None:
        poses, joints = rescan_poses(refined, station)
        path = write_atomic(args.scan_poses, scan_pose_table(poses, joints))
        print(f"wrote {path}: {sum(len(p) for p in poses)} re-scan poses, one per waypoint of "
              f"{args.waypoints}; record a profile at each after the fill (the layout 'crackfill "
              f"refine --profiles' reads), then run: crackfill touch-up DIR --waypoints "
              f"{args.waypoints} --model MODEL.json -o touch_up.json")
        return 0
    model = ExtrusionModel.load(args.model)
    result, selection, fill = from_recorded(refined, args.post_scans, model, station)
    summary = fill.summary()
    print(f"re-scan: fill error eps mean {summary['eps_mean']:.3f}, signed "
          f"{summary['eps_signed_mean']:+.3f} ({summary['n_points']} points measured, "
          f"{summary['n_failed']} failed)")
    print(selection.describe())
    if result is None:
        print("nothing to touch up: no plan written")
        return 0
    path = result.save(args.output)
    print(describe(result))
    print(f"wrote {path}")
    return 0


def _compile(args: argparse.Namespace) -> int:
    from datetime import datetime, timezone
    from pathlib import Path

    from crackfill.fileio import check_output_file, output_folder, read_json, write_atomic
    from crackfill.fillplan import FillPlan
    from crackfill.urscript import compiler

    check_output_file(args.output)
    # read_json: a folder or a binary file is one line naming it (as FillPlan.load says)
    plan = FillPlan.from_dict(read_json(args.plan, missing="no such plan file: make one with "
                                        "'crackfill plan'"), source=str(args.plan))
    station = file_station(args.station, plan.station, args.plan, made="made for",
                            holds="poses", verb="compile")
    timestamp = (datetime.now(timezone.utc).isoformat(timespec="seconds")
                 if args.timestamp else None)
    from_stroke = args.from_stroke
    extra = station.plan.first_dwell_extra
    polyscope = None if args.polyscope is None else compiler.parse_polyscope(args.polyscope)
    texts = compiler.compile_programs(plan, target=args.target, timestamp=timestamp,
                                      station=station, from_stroke=from_stroke,
                                      first_dwell_extra=extra, polyscope=polyscope)
    out = Path(args.output)
    paths = [out] if len(texts) == 1 else [
        out.with_name(f"{out.stem}_{j}{out.suffix}") for j in range(1, len(texts) + 1)]
    with output_folder(out.parent) as folder:  # every program or none
        for path, text in zip(paths, texts):  # every text is made before the first is written
            write_atomic(folder / path.name, text)
    for path, text in zip(paths, texts):
        stats = compiler.program_stats(text)
        print(f"wrote {path}: {stats.lines} lines, {stats.motion_statements} motion statements "
              f"({stats.motion_targets} motion targets), {stats.bytes / 1e3:.1f} kB, "
              f"{args.target} form")
    print(f"station rules: {station.name}, no error ({station.source})")
    if from_stroke > 1:
        n = len(plan.strokes)
        dwell = compiler.resume_stroke(plan, from_stroke, extra).dwell
        print(f"resumed at stroke {from_stroke} of {n}: strokes {from_stroke}-{n} from stroke "
              f"{from_stroke}'s approach, priming dwell {dwell:.3f} s (its own "
              f"{plan.strokes[from_stroke - 1].dwell:.3f} s + [plan] first_dwell_extra_s "
              f"{dwell - plan.strokes[from_stroke - 1].dwell:.3f} s); strokes 1-"
              f"{from_stroke - 1} are left out (filled before the stop)")
    if len(texts) > 1:
        print(f"the plan needs {len(texts)} programs (at most {compiler.MAX_MOTION_STATEMENTS} "
              f"motion statements and {compiler.MAX_PROGRAM_BYTES / 1e3:.0f} kB each): run "
              "them in order")
    return 0


def add_commands(sub) -> None:
    calibrate_cmd = sub.add_parser(
        "calibrate",
        help="extrusion calibration: bead area per speed, the fitted model and Table 1",
        description="The paper's extrusion calibration (sections 3.1 and 5.1). One 150 mm strip "
        "per speed is printed at constant flow on a flat plate (all in one program), the inner "
        "100 mm of each is laser-scanned every 10 mm across it, and the bead area above the "
        "surface gives the mean and std per speed (Table 1). A = Q / v and A = c v^-p are "
        "fitted (least squares, with uncertainties) and the better one by residual standard "
        "error is kept. By default this runs on the simulated station (its [calibration] "
        "table places the strips); --from-profiles fits recorded profiles instead, and "
        "--emit-script writes the URScript program that prints the strips on the robot. "
        "Writes DIR/model.json (for 'crackfill plan --model'), DIR/table1.csv, "
        "DIR/calibration.png (like the paper's Fig. 12) and, for a simulated run, the "
        "profiles in DIR/profiles/speed_<mm/s>.csv.",
        epilog="examples:\n"
        "  crackfill calibrate --out cal/                     simulated, default station\n"
        "  crackfill calibrate stations/ur10e_bench.toml --speeds 6,8,10,15,20 --seed 3 "
        "--out cal/\n"
        "  crackfill calibrate --emit-script strips.script     the program for the robot\n"
        "  crackfill calibrate --from-profiles scans/ --out cal/\n"
        "      scans/ holds one CSV per strip named speed_<mm/s>.csv (speed_6.csv, "
        "speed_7.5.csv),\n"
        "      header profile,x_mm,z_mm (or x_mm,z_mm), laser frame, the line across the strip\n"
        "      and aimed at its centreline, nan where a point has no return\n"
        "  crackfill calibrate --from-profiles run1/ run2/ run3/ --out cal/\n"
        "      three runs of the strips program ([calibration] runs), a folder each, pooled",
    )
    calibrate_cmd.add_argument("station", nargs="?", default=None,
                               help="station file or shipped name (default: the default station)")
    calibrate_cmd.add_argument("--speeds", type=_speeds_mm_s, default=None, metavar="MM_S,...",
                               help="strip speeds in mm/s, comma-separated (default: the "
                               "station's [calibration] speeds_mm_s, 6,8,10,15,20)")
    calibrate_cmd.add_argument("--out", metavar="DIR", default=None, help="output folder")
    calibrate_cmd.add_argument("--seed", type=seed_arg, default=0,
                               help="random seed of the simulated run (default 0)")
    calibrate_cmd.add_argument("--from-profiles", metavar="DIR", nargs="+", default=None,
                               help="fit recorded profiles (speed_<mm/s>.csv files) instead of "
                               "simulating; one folder per run of the strips program "
                               "([calibration] runs), each strip's profiles pooled")
    calibrate_cmd.add_argument("--emit-script", metavar="FILE", default=None,
                               help="write the URScript program that prints the strips")
    calibrate_cmd.set_defaults(func=_calibrate)

    plan_cmd = sub.add_parser(
        "plan",
        help="plan the fill of refined cracks: a speed at every point, flow events, moves",
        description="Read refined waypoints (WAYPOINTS.json from 'crackfill refine' or "
        "'crackfill run': laser-corrected points, normals and the open area at each point) and "
        "an extrusion model (MODEL.json from 'crackfill calibrate'), and write the fill plan "
        "PLAN.json: per stroke the approach, the flow-on dwell, the tool poses with the TCP "
        "speed and blend radius at each point, the flow-off point and the retract, with the "
        "estimated cycle time and material. --speed adaptive (default) lays the measured area "
        "times the overfill factor at each point; --speed N lays everything at N mm/s (the "
        "paper's Table 2). Every speed stays within the calibrated range and the robot's "
        "limits; points that need more material than one pass at the slowest calibrated speed "
        "get extra passes (station [plan] allow_extra_passes, max_passes). Prints a summary; "
        "warnings (overfill, extrapolation) go to stderr. The station defaults to the one the "
        "waypoints were measured on.",
        epilog="examples:\n  crackfill plan out/waypoints.json --model model.json -o plan.json\n"
        "  crackfill plan out/waypoints.json --model model.json --speed 10 -o plan_10.json\n"
        "  crackfill plan out/waypoints.json --model model.json --cracks 1,3 --overfill 1.1 \\\n"
        "      --station stations/ur10e_bench.toml -o plan.json",
    )
    plan_cmd.add_argument("waypoints", help="refined waypoints JSON (crackfill refine writes one)")
    plan_cmd.add_argument("--model", required=True, metavar="MODEL.json",
                          help="extrusion model JSON (crackfill calibrate writes one)")
    plan_cmd.add_argument("--station", default=None,
                          help="station file or shipped name (default: the waypoints' station)")
    plan_cmd.add_argument("--speed", default="adaptive", metavar="adaptive|N",
                          help="'adaptive' (default) or a fixed TCP speed in mm/s")
    plan_cmd.add_argument("--cracks", default=None, metavar="IDS",
                          help="plan only these crack ids, comma-separated (e.g. 1,3)")
    plan_cmd.add_argument("--overfill", type=float, default=None, metavar="F",
                          help="target bead area over the measured area (default: the "
                          "station's [plan] overfill, 1)")
    plan_cmd.add_argument("-o", "--output", required=True, metavar="PLAN.json",
                          help="fill plan file to write")
    plan_cmd.set_defaults(func=_plan)

    touch = sub.add_parser(
        "touch-up",
        help="plan a touch-up from the profiles recorded after a fill",
        description="Read the profiles recorded after a fill at the waypoints' re-scan poses "
        "(POST_SCANS: a folder in the layout 'crackfill refine --profiles' reads), measure what "
        "is still open at each point, and plan strokes over the stretches open beyond the "
        "station's [plan] touch_up_tolerance (and touch_up_floor_mm2), with speeds from the "
        "extrusion model for the area still open; no paste where the crack is level or "
        "overfilled, nor where a bead would overfill more than it fills (said, with the points "
        "and why). Writes PLAN.json for 'crackfill compile', as 'crackfill plan' does, or "
        "nothing when nothing is left to lay. --scan-poses FILE writes where to record the "
        "profiles instead.",
        epilog="examples:\n  crackfill touch-up --waypoints out/waypoints.json --scan-poses "
        "rescan_poses.csv\n  crackfill touch-up post_scans/ --waypoints out/waypoints.json "
        "--model out/model.json -o touch_up.json\n  crackfill compile touch_up.json -o "
        "touch_up.script",
    )
    touch.add_argument("post_scans", nargs="?", default=None, metavar="POST_SCANS",
                       help="folder of the profiles recorded after the fill (stroke_<k>.csv or "
                       "stroke_<k>_point_<i>.csv)")
    touch.add_argument("--waypoints", required=True, metavar="WAYPOINTS.json",
                       help="the refined waypoints the fill was planned from")
    touch.add_argument("--model", metavar="MODEL.json", help="extrusion model JSON")
    touch.add_argument("--station", default=None,
                       help="station file or shipped name (default: the waypoints' station)")
    touch.add_argument("--scan-poses", metavar="FILE",
                       help="write the re-scan poses (CSV) to record the profiles at, and stop")
    touch.add_argument("-o", "--output", metavar="PLAN.json", help="touch-up plan to write")
    touch.set_defaults(func=_touch_up)

    compile_cmd = sub.add_parser(
        "compile",
        help="write the URScript program of a fill plan",
        description="Turn a fill plan (plan.json from 'crackfill plan') into a URScript program "
        "for the UR10e, byte for byte the same for the same plan. --target socket writes "
        "'def crackfill_fill(): ... end' to send to port 30002; --target pendant writes a file "
        "for a PolyScope Script node (the def followed by its call). A plan too big for one "
        "program is split at stroke boundaries into OUT_1.script, OUT_2.script, ... to run "
        "in order. Every program is checked with the station's rules first (those of "
        "'crackfill check': TCP speed and acceleration, workspace, joint speeds, blends, the "
        "extruder left on or dwelling past [extruder] max_dwell_s) and nothing is written if "
        "one fails: the error names the plan stroke and point. Prints the lines, motion "
        "statements, motion targets and size of each file. --from-stroke K resumes a stopped "
        "fill: strokes K..N only (numbered as in the whole plan, as 'crackfill upload' names "
        "them when a run stops), stroke K from its approach with the priming of a first "
        "stroke.",
        epilog="examples:\n  crackfill compile plan.json -o fill.script\n"
        "  crackfill compile plan.json -o fill_pendant.script --target pendant --timestamp\n"
        "  crackfill compile plan.json -o resume.script --from-stroke 3\n"
        "      (after 'crackfill upload' stopped at stroke 3: strokes 3..N)\n"
        "  crackfill compile plan.json -o fill.script --polyscope 5.8\n"
        "      (a controller older than PolyScope 5.10: set_payload for set_target_payload)",
    )
    compile_cmd.add_argument("plan", help="fill plan JSON file (crackfill plan writes one)")
    compile_cmd.add_argument("-o", "--output", required=True, metavar="OUT.script",
                             help="program file to write (OUT_1.script, ... when split)")
    compile_cmd.add_argument("--target", choices=("socket", "pendant"), default="socket",
                             help="program form (default socket)")
    compile_cmd.add_argument("--station", default=None,
                             help="station file or shipped name whose rules the program must "
                             "pass (default: the shipped station the plan was made for)")
    compile_cmd.add_argument("--timestamp", action="store_true",
                             help="write the UTC time in the header (the file then differs "
                             "from run to run)")
    compile_cmd.add_argument("--from-stroke", type=int, default=1, metavar="K",
                             help="resume a stopped fill at stroke K (1-based, the number "
                             "upload's stop message gives): the program holds strokes K..N, "
                             "stroke K's approach and priming dwell plus the station's [plan] "
                             "first_dwell_extra_s (default 1: the whole plan)")
    compile_cmd.add_argument("--polyscope", default=None, metavar="X.Y",
                             help="the robot's PolyScope version, e.g. 5.8: written in the "
                             "header ('# for PolyScope X.Y or later', which upload compares "
                             "with the robot's); below 5.10 the payload is set with "
                             "set_payload(m, cog), as set_target_payload came with 5.10 "
                             "(default: 5.10 or later, no such header line)")
    compile_cmd.set_defaults(func=_compile)
