"""Crack Repair > Generate Program: plan, compile and check the fill; a RoboDK preview program.

crackfill.plan.plan with the extrusion model of the settings (``model``: a JSON file written
by ``crackfill calibrate``), crackfill.urscript.compiler.compile_plan and
crackfill.urscript.check.check; writes plan.json and fill.script to the work folder. With the
setting ``from_stroke`` K above 1 it plans nothing: it resumes a stopped fill from the
plan.json that ran, compiling strokes K..N (``crackfill compile --from-stroke K``) into
resume.script.

The RoboDK program (setting ``program``) is made from the same lowering as the compiled
script (crackfill.fillplan.plan_items, the program's semantics): the move home and each stroke's
approach as joint targets (``movej`` to ``q_home`` and ``q_approach``, so RoboDK takes the
arm configuration the script takes), the descent (through the point where the flow goes on,
for a stroke switched on on the way down), one target per planned point under the
frame "Crack Repair targets" at its planned speed (mm/s) and blend (mm), the priming dwell
as a pause, the extruder output switched where the plan switches it, the retract and the
move home. It is for preview: the robot runs the script.
"""

import _crackrepair as cr

TARGETS_FRAME = "Crack Repair targets"


def _plan(session):
    import warnings

    from crackfill.fillplan import parse_speed
    from crackfill.plan import plan, PlanWarning

    settings, station = session.settings, session.station
    strokes = session.waypoints()
    model = session.model()
    speed = parse_speed(settings["speed"], what="setting speed =")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PlanWarning)
        result = plan(strokes, model, station, speed=speed)
    notes = [str(w.message) for w in caught if issubclass(w.category, PlanWarning)]
    return result, notes


def _target_names(first: int, strokes) -> list[str]:
    """Names of the preview's targets in the order of plan_items' moves: home, per stroke
    (numbered as in the whole plan) its approach, where the flow goes on during the descent
    (a stroke with a lead), its points, its retract, home."""
    names = ["home start"]
    for k, stroke in enumerate(strokes, start=first):
        names += [f"s{k} approach"] + ([f"s{k} flow on"] if stroke.lead > 0 else [])
        names += [f"s{k} p{i}" for i in range(len(stroke.poses))]
        names.append(f"s{k} retract")
    return names + ["home end"]


def _program(session, fill_plan, from_stroke: int = 1, first_dwell_extra: float = 0.0,
             name: str | None = None):
    """The RoboDK preview program ``name`` (default: the setting ``program``) of strokes
    ``from_stroke``..N of ``fill_plan``, from :func:`crackfill.fillplan.plan_items` (see the
    module doc); returns its number of targets."""
    import dataclasses

    import numpy as np
    from robodk import robolink

    from crackfill.motion_items import Event, Move, Wait
    from crackfill.fillplan import EXTRUDER_EVENT, plan_items
    from crackfill.urscript.compiler import resume_stroke

    rdk = session.rdk
    robot = session.robot()
    nozzle = session.item(cr.NOZZLE, robolink.ITEM_TYPE_TOOL, "nozzle tool")
    # another program than the fill's (a touch-up) keeps its targets under a frame of its own
    frame_name = TARGETS_FRAME if name is None else f"{TARGETS_FRAME} ({name})"
    name = name or session.settings["program"]
    cr.replace_item(session, name, robolink.ITEM_TYPE_PROGRAM)
    cr.replace_item(session, frame_name, robolink.ITEM_TYPE_FRAME)
    frame = rdk.AddFrame(frame_name, robot.Parent())   # identity: the robot base frame
    prog = rdk.AddProgram(name, robot)
    prog.setPoseFrame(frame)
    prog.setPoseTool(nozzle)

    strokes = (resume_stroke(fill_plan, from_stroke, first_dwell_extra),
               *fill_plan.strokes[from_stroke:])
    shown = dataclasses.replace(fill_plan, strokes=strokes)
    items = plan_items(shown)
    names = iter(_target_names(from_stroke, strokes))
    n_moves = sum(isinstance(item, Move) for item in items)
    if n_moves != len(_target_names(from_stroke, strokes)):
        raise cr.AddinError(f"the plan's program has {n_moves} moves, the preview expected "
                            f"{len(_target_names(from_stroke, strokes))}: this add-in does not "
                            "match this crackfill")
    for item in items:
        if isinstance(item, Move):
            target = rdk.AddTarget(f"{cr.TARGET_PREFIX}{next(names)}", frame, robot)
            if item.kind == "movej":
                # a joint target: RoboDK moves to these joints, as movej(q) does on the robot
                target.setAsJointTarget()
                target.setJoints(np.degrees(item.target).tolist())
                # setSpeed(mm/s, deg/s, mm/s^2, deg/s^2), -1 = no change (robolink.py)
                prog.setSpeed(-1, float(np.degrees(item.v)), -1, float(np.degrees(item.a)))
                prog.setRounding(0)
                prog.MoveJ(target)
            else:                 # movel (descent, retract) and movep (process): one pose
                target.setPose(cr.to_mat(item.target))
                prog.setSpeed(float(item.v) * 1e3, -1, float(item.a) * 1e3, -1)
                prog.setRounding(float(item.r) * 1e3)
                prog.MoveL(target)
        elif isinstance(item, Wait):
            prog.Pause(float(item.seconds) * 1e3)           # ms
        elif isinstance(item, Event) and item.name == EXTRUDER_EVENT:
            output, on = item.value
            prog.setDO(int(output), 1 if on else 0)
    return n_moves


def generate(session):
    from crackfill.fileio import write_atomic
    from crackfill.fillplan import FillPlan
    from crackfill.urscript.compiler import make_program, resume_stroke

    station = session.station
    from_stroke = int(session.settings["from_stroke"])
    extra = station.plan.first_dwell_extra
    if from_stroke > 1:
        plan_path = session.path("plan.json")
        if not plan_path.exists():
            raise cr.AddinError(f"setting from_stroke={from_stroke}: {plan_path} (the plan that "
                                "ran) does not exist: generate the whole program first "
                                "(from_stroke=1)")
        fill_plan = FillPlan.load(plan_path)
        if fill_plan.station != station.name:
            raise cr.AddinError(f"{plan_path} was made for station {fill_plan.station!r}, the "
                                f"settings name {station.name!r}")
        resume_stroke(fill_plan, from_stroke)          # refuses a stroke outside the plan
        notes = []
        script = session.path("resume.script")
    else:
        fill_plan, notes = _plan(session)
        script = session.path("fill.script")
    for note in notes:
        print(f"Crack Repair: Generate Program: warning: {note}")
    program = make_program(fill_plan, station, from_stroke=from_stroke, filename=str(script))
    text, diagnostics = program.text, program.diagnostics
    if from_stroke == 1:
        fill_plan.save(session.path("plan.json"))
    write_atomic(script, text)
    n_targets = _program(session, fill_plan, from_stroke, extra)
    n = len(fill_plan.strokes)
    what = (f"{n} stroke(s), {fill_plan.n_points} points, est. {fill_plan.cycle_time:.1f} s, "
            f"{fill_plan.volume * 1e9:.0f} mm^3" if from_stroke == 1 else
            f"resumed at stroke {from_stroke} of {n}: strokes {from_stroke}-{n} of "
            f"{session.path('plan.json')}")
    return (f"{what}; wrote {script} ({len(diagnostics)} warning(s)); RoboDK program "
            f"{session.settings['program']!r} with {n_targets} targets")


if __name__ == "__main__":
    cr.run_action("Generate Program", generate)
