"""Crack Repair > Touch Up: plan a touch-up of what a fill left open, from the re-scan.

RoboDK's simulation lays no paste, so the re-scan after a fill is the real scanner's: the
profiles recorded after the fill at the re-scan poses, in the work folder's ``post_scans/``
(the layout ``crackfill refine --profiles`` reads). Without that folder the action writes
``rescan_poses.csv`` (where to record them) and says so. With it, crackfill.touchup measures
what is still open at each point, plans strokes over the stretches open beyond the station's
``[plan] touch_up_tolerance`` (what it leaves, and why, is in the message), writes
touch_up.plan.json and touch_up.script (compiled and checked as Generate Program's) and
builds the RoboDK preview program ``<program> touch-up`` the same way.
"""

import _crackrepair as cr


def touch_up(session):
    from crackfill.fileio import write_atomic
    from crackfill.recorded import scan_pose_table
    from crackfill.touchup import from_recorded, rescan_poses
    from crackfill.urscript.compiler import make_program

    from GenerateProgram import _program

    station = session.station
    refined = session.waypoints()
    scans = session.path("post_scans")
    if not scans.is_dir():
        poses, joints = rescan_poses(refined, station)
        path = write_atomic(session.path("rescan_poses.csv"), scan_pose_table(poses, joints))
        return (f"no re-scan yet: wrote {path} ({sum(len(p) for p in poses)} poses); record a "
                f"profile at each after the fill into {scans} (stroke_<k>.csv), then run Touch "
                "Up again")
    model = session.model()
    plan, selection, _ = from_recorded(refined, scans, model, station)
    if plan is None:
        return f"nothing to touch up: {selection.describe()}"
    script = session.path("touch_up.script")
    program = make_program(plan, station, filename=str(script))
    plan.save(session.path("touch_up.plan.json"))
    write_atomic(script, program.text)
    name = f"{session.settings['program']} touch-up"
    n_targets = _program(session, plan, name=name)
    return (f"{selection.describe()}; {len(plan.strokes)} stroke(s), est. "
            f"{plan.cycle_time:.1f} s, {plan.volume * 1e9:.0f} mm^3; wrote {script} "
            f"({len(program.diagnostics)} warning(s)); RoboDK program {name!r} with "
            f"{n_targets} targets")


if __name__ == "__main__":
    cr.run_action("Touch Up", touch_up)
