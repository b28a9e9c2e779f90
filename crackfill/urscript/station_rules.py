"""The station rules of ``crackfill check``: the program run by the interpreter on the
station and its values checked (workspace, TCP speeds and accelerations, movej joint speeds,
blends, the extruder left on or dwelling, runtime errors). The rules are listed in
:mod:`crackfill.urscript.check`'s module doc; :func:`check_station_rules` is what
:func:`crackfill.urscript.check.check` runs when it is given a station."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from crackfill import kinematics
from crackfill.errors import CrackfillError
from crackfill.motion_items import Move, Wait
from crackfill.urscript import interpret
from crackfill.urscript import syntax as ast
from crackfill.urscript.check import Diagnostic, Static, assigned_names, call_arg, constant
from crackfill.urscript.interpret import EXTRUDER_EVENTS

__all__ = ["check_station_rules", "LOW_BLEND_SPEED"]


#: Below this TCP speed (m/s) a blend draws a warning (FACTS.md: spikes reported at 1-5 mm/s).
LOW_BLEND_SPEED = 0.005


class _Flow:
    """Possible states (a frozenset of bools) of one digital output along every path."""

    ALL = frozenset({True, False})
    NONE = frozenset()

    def __init__(self, program: ast.Program, functions: dict, setters: set, number: int):
        self.program = program
        self.functions = functions
        self.setters = setters
        self.number = number
        self.exits: dict = {}  # (line, col) -> [kind, states]
        self.memo: dict = {}
        self.active: set = set()
        self.env: dict = {}  # parameter -> literal value, in the function analysed now

    def exit(self, node_pos, kind, state):
        entry = self.exits.setdefault(node_pos, [kind, frozenset()])
        entry[1] = entry[1] | state

    def run(self, main, first_level):
        state = frozenset({False})  # off before the program starts
        ctx = {"breaks": [], "continues": [], "returns": [], "main": True}
        end = self.block(first_level, state, ctx)
        if main is not None:
            self.exit((main.end_line, main.end_col), "end", end)
        else:
            self.exit((self.program.end_line, self.program.end_col), "end", end)
        return self.exits

    def block(self, body, state, ctx):
        for stmt in body:
            if not state:
                return state
            state = self.stmt(stmt, state, ctx)
        return state

    def stmt(self, stmt, state, ctx):
        t = type(stmt)
        if t is ast.ExprStmt:
            return self.expr(stmt.expr, state)
        if t is ast.Assign:
            return self.expr(stmt.value, state)
        if t is ast.If:
            out = self.NONE
            for branch in stmt.branches:
                state = self.expr(branch.cond, state)
                c = constant(branch.cond)
                if c is False:
                    continue
                out |= self.block(branch.body, state, ctx)
                if c is True:
                    return out
            if stmt.orelse is not None:
                return out | self.block(stmt.orelse, state, ctx)
            return out | state
        if t is ast.While:
            c = constant(stmt.cond)
            if c is False:
                return state
            inner = {"breaks": [], "continues": [], "returns": ctx["returns"],
                     "main": ctx["main"]}
            s = state
            for _ in range(8):
                s = self.expr(stmt.cond, s)
                body_out = self.block(stmt.body, s, inner)
                new = s | body_out | frozenset().union(*inner["continues"])
                if new == s:
                    break
                s = new
            out = frozenset().union(*inner["breaks"])
            return out if c is True else out | s
        if t is ast.Halt:
            self.exit((stmt.line, stmt.col), "halt", state)
            return self.NONE
        if t is ast.Return:
            if stmt.value is not None:
                state = self.expr(stmt.value, state)
            if ctx["main"]:
                self.exit((stmt.line, stmt.col), "return", state)
            else:
                ctx["returns"].append(state)
            return self.NONE
        if t is ast.Break:
            ctx["breaks"].append(state)
            return self.NONE
        if t is ast.Continue:
            ctx["continues"].append(state)
            return self.NONE
        return state

    def expr(self, node, state):
        t = type(node)
        if t is ast.Num or t is ast.Str or t is ast.Bool or t is ast.Name:
            return state
        if t is ast.Call:
            for a in node.args:
                state = self.expr(a, state)
            for k in node.keywords:
                state = self.expr(k.value, state)
            return self.call(node, state)
        if t is ast.PoseLit or t is ast.ListLit:
            for item in node.items:
                if type(item) is not ast.Num:
                    state = self.expr(item, state)
            return state
        if t is ast.Binary:
            return self.expr(node.right, self.expr(node.left, state))
        if t is ast.Unary:
            return self.expr(node.operand, state)
        if t is ast.Index:
            return self.expr(node.index, self.expr(node.obj, state))
        if t is ast.Element:
            return self.expr(node.j, self.expr(node.i, self.expr(node.obj, state)))
        return state

    def value(self, node):
        """A literal's value, or that of a parameter called with a literal, else None."""
        if node is None:
            return None
        if type(node) is ast.Name:
            return self.env.get(node.id)
        return constant(node)

    def call(self, node: ast.Call, state):
        name = node.name
        if name in self.setters:
            n = self.value(call_arg(node, 0, "n"))
            b = self.value(call_arg(node, 1, "b"))
            if isinstance(b, int) and not isinstance(b, bool) and b in (0, 1):
                b = bool(b)
            b_states = frozenset({b}) if isinstance(b, bool) else self.ALL
            if n is None:
                return state | b_states
            return b_states if n == self.number else state
        f = self.functions.get(name)
        if f is None or f.kind != "def":
            return state
        # Literal arguments follow the call into the body (extruder(True)), unless the
        # function assigns to that parameter.
        assigned: set = set()
        assigned_names(f.body, set(), assigned, set())
        env = {}
        for i, p in enumerate(f.params):
            arg = node.args[i] if i < len(node.args) else next(
                (k.value for k in node.keywords if k.name == p.name), p.default)
            v = self.value(arg)
            if v is not None and p.name not in assigned:
                env[p.name] = v
        key = (name, state, tuple(sorted(env.items(), key=lambda kv: kv[0])))
        if key in self.memo:
            return self.memo[key]
        if name in self.active:  # recursion: anything may happen
            return self.ALL
        self.active.add(name)
        saved, self.env = self.env, env
        ctx = {"breaks": [], "continues": [], "returns": [], "main": False}
        out = self.block(f.body, state, ctx)
        out = out.union(*ctx["returns"])
        self.env = saved
        self.active.discard(name)
        self.memo[key] = out
        return out


def _values(program, execution, station, lines: list[str], out: list):
    items = execution.items
    T_tcp = (execution.T_flange_tcp if execution.T_flange_tcp is not None
             else station.tool.T_flange_tcp)
    dh = station.robot.dh
    found: dict = defaultdict(list)  # (rule, severity, line) -> messages

    def note(rule, j, severity, message):  # about moves[j]
        k, m = moves[j]
        found[(rule, severity, m.line)].append((message, k))

    moves = [(k, m) for k, m in enumerate(items) if isinstance(m, Move)]
    if not moves:
        return
    kinds = np.array([m.kind for _, m in moves])
    P = np.empty((len(moves), 3))
    for j, (_, m) in enumerate(moves):
        if m.kind == "movej":
            P[j] = (kinematics.forward(m.target, dh=dh) @ T_tcp)[:3, 3]
        else:
            P[j] = m.target[:3, 3]
    lo = np.asarray(station.safety.workspace_min)
    hi = np.asarray(station.safety.workspace_max)
    box = (f"x {lo[0] * 1e3:g}..{hi[0] * 1e3:g}, y {lo[1] * 1e3:g}..{hi[1] * 1e3:g}, "
           f"z {lo[2] * 1e3:g}..{hi[2] * 1e3:g} mm")
    outside = np.any((P < lo) | (P > hi), axis=1)
    for j in np.flatnonzero(outside):
        m, p = moves[j][1], P[j]
        axes = [f"{'xyz'[i]} = {p[i] * 1e3:.1f} mm" for i in range(3)
                if p[i] < lo[i] or p[i] > hi[i]]
        note("workspace", j, "error",
             f"{m.kind} target [{p[0] * 1e3:.1f}, {p[1] * 1e3:.1f}, {p[2] * 1e3:.1f}] mm "
             f"is outside the station's workspace box ({', '.join(axes)}; box {box}, "
             "station [safety] workspace_min_mm/workspace_max_mm)")
    v = np.array([m.v for _, m in moves])
    a = np.array([m.a for _, m in moves])
    linear = kinds != "movej"
    v_max = station.tcp_speed_max
    a_max = station.robot.tcp_accel_max
    for j in np.flatnonzero(linear & (v > v_max + 1e-12)):
        m = moves[j][1]
        note("tcp-speed", j, "error",
             f"{m.kind} speed v = {m.v * 1e3:g} mm/s is above the station's TCP speed limit "
             f"{v_max * 1e3:g} mm/s (tcp_speed_max_mm_s in [robot] and [safety])")
    for j in np.flatnonzero(linear & (a > a_max + 1e-12)):
        m = moves[j][1]
        note("tcp-accel", j, "error",
             f"{m.kind} acceleration a = {m.a * 1e3:g} mm/s^2 is above the station's limit "
             f"{a_max * 1e3:g} mm/s^2 ([robot] tcp_accel_max_mm_s2)")
    joint_max = np.asarray(station.joint_speed_max)
    for j in np.flatnonzero(~linear):
        k, m = moves[j]
        q0 = execution.q_before.get(k)
        if q0 is None:
            continue
        dq = np.abs(np.asarray(m.target, dtype=float) - q0)
        lead = float(dq.max())
        if lead <= 1e-12:
            continue
        speeds = m.v * dq / lead
        over = np.flatnonzero(speeds > joint_max + 1e-9)
        if len(over):
            i = int(over[0])
            note("joint-speed", j, "error",
                 f"movej v = {m.v:g} rad/s moves joint {i + 1} at "
                 f"{math.degrees(speeds[i]):.1f} deg/s, above its limit "
                 f"{math.degrees(joint_max[i]):.1f} deg/s (joint_speed_max_deg_s)")
    # Blends: between consecutive moves not separated by a wait (events do not stop a blend).
    blended = [m.r > 0 and j + 1 < len(moves)
               and not any(isinstance(i, Wait) for i in items[k + 1:moves[j + 1][0]])
               for j, (k, m) in enumerate(moves)]
    for j, (k, m) in enumerate(moves):
        if not blended[j]:
            continue
        prev_p = P[j - 1] if j > 0 else None
        nxt = moves[j + 1]
        p, p_next = P[j], P[j + 1]
        seg_out = float(np.linalg.norm(p_next - p))
        r_next = nxt[1].r if blended[j + 1] else 0.0
        if m.r + r_next > seg_out + 1e-12:
            note("blend-overlap", j, "error",
                 f"blend r = {m.r * 1e3:g} mm here and r = {r_next * 1e3:g} mm at the next "
                 f"target (line {nxt[1].line}) add up to more than the "
                 f"{seg_out * 1e3:.2f} mm between the targets: the blends overlap and the "
                 "controller skips a move ('Overlapping Blends')")
        else:
            seg_in = float(np.linalg.norm(p - prev_p)) if prev_p is not None else math.inf
            shortest = min(seg_in, seg_out)
            if m.r > 0.5 * shortest + 1e-12:
                note("blend-overlap", j, "warning",
                     f"blend r = {m.r * 1e3:g} mm is more than half of the adjacent "
                     f"{shortest * 1e3:.2f} mm segment: keep r below 40-50 % of the shorter "
                     "neighbouring segment")
        if m.kind in ("movel", "movep") and m.v < LOW_BLEND_SPEED:
            note("blend-low-speed", j, "warning",
                 f"blend r = {m.r * 1e3:g} mm at {m.v * 1e3:g} mm/s: blends below "
                 f"{LOW_BLEND_SPEED * 1e3:g} mm/s have been reported to spike the TCP speed; "
                 "use r = 0 or a higher speed")
    # The TCP the poses refer to.
    def col(line):
        text = lines[line - 1] if 0 < line <= len(lines) else ""
        return len(text) - len(text.lstrip()) + 1

    first_move_line = moves[0][1].line
    if execution.T_flange_tcp is None:
        out.append(Diagnostic(first_move_line, col(first_move_line), "warning",
                              "no set_tcp before the first move: the robot uses the TCP "
                              "active in its installation (crackfill assumed the station's "
                              "nozzle)", "tcp"))
    else:
        d = float(np.linalg.norm(execution.T_flange_tcp[:3, 3]
                                 - station.tool.T_flange_tcp[:3, 3]))
        R = execution.T_flange_tcp[:3, :3].T @ station.tool.T_flange_tcp[:3, :3]
        angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2))))
        if d > 1e-4 or angle > 0.05:
            out.append(Diagnostic(execution.tcp_line, col(execution.tcp_line), "warning",
                                  f"set_tcp differs from the station's nozzle TCP by "
                                  f"{d * 1e3:.1f} mm and {angle:.2f} deg: the poses put "
                                  "another point on the path", "tcp"))
    for (rule, severity, line), messages in found.items():
        text = messages[0][0] + _through_calls(execution, line, [k for _, k in messages])
        out.append(Diagnostic(line, col(line), severity, text, rule, item=messages[0][1]))


def _through_calls(execution, line: int, ks: list) -> str:
    """What follows the message of a value rule found at ``line`` for items ``ks`` (the
    first is the one the message describes): the user-function call that issued it, when
    the line is inside a function (``Execution.call_lines``: the outermost call, the one
    whose arguments hold the data), and how many more items of this line are at fault,
    with the other calls they came from."""
    first = execution.call_line(ks[0])
    text = f" (in the call at line {first})" if first and first != line else ""
    more = len(ks) - 1
    if not more:
        return text
    others = sorted({execution.call_line(k) for k in ks[1:]} - {0, first, line})
    if not others:
        return text + f" (and {more} more from this line)"
    shown = ", ".join(str(c) for c in others[:5]) + (", ..." if len(others) > 5 else "")
    calls = "call" if len(others) == 1 else "calls"
    return text + f" (and {more} more from this line, from the {calls} at line(s) {shown})"


def _simulated_speed(execution, motion, station, lines, out: list):
    """Warn where the timed path of a ``movej`` goes faster than the TCP speed limit."""
    joint_moves = [k for k, m in enumerate(execution.items)
                   if isinstance(m, Move) and m.kind == "movej"]
    limit = station.tcp_speed_max
    for k in joint_moves:
        t0, t1 = motion.spans[k]
        i0, i1 = np.searchsorted(motion.t, [t0, t1])
        if i1 <= i0:
            continue
        peak = float(np.max(motion.speed[i0:i1 + 1]))
        if peak > limit * 1.001:
            m = execution.items[k]
            text = lines[m.line - 1] if 0 < m.line <= len(lines) else ""
            out.append(Diagnostic(
                m.line, len(text) - len(text.lstrip()) + 1, "warning",
                f"this movej moves the TCP at up to {peak * 1e3:.0f} mm/s (simulated), above "
                f"the station's {limit * 1e3:g} mm/s: the controller slows it down or stops, "
                "and the cycle time is longer than simulated; lower v"
                + _through_calls(execution, m.line, [k]), "tcp-speed"))


def _duration_text(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.2f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min ({seconds:,.0f} s)"
    return f"{seconds / 3600:,.1f} h ({seconds:,.0f} s)"


def _dwell(execution, motion, station, lines, out: list):
    """Error where the extruder is on while the TCP stands still for longer than the
    station's ``[extruder] max_dwell_s``.

    From the timed run: the TCP stands still outside the spans of the moves that move it (a
    linear move of some length, a movej whose TCP path moves); the extruder is on between
    the events that switch the station's output on and off (or the program's end). Each
    stretch where both hold longer than the limit is named by the wait (or still movej)
    that takes most of it, else by the statement that switched the extruder on."""
    limit = float(station.extruder.max_dwell)
    bank, number = station.extruder.output, station.extruder.digital_out
    event = EXTRUDER_EVENTS[bank]
    items, spans = execution.items, motion.spans
    on_spans = []  # (start, end, item index of the switch-on)
    since = None
    index = {id(item): k for k, item in enumerate(items)}
    for t, e in motion.events:
        if e.name != event or e.value[0] != number:
            continue
        if e.value[1] and since is None:
            since = (float(t), index[id(e)])
        elif not e.value[1] and since is not None:
            on_spans.append((since[0], float(t), since[1]))
            since = None
    if since is not None:
        on_spans.append((since[0], float(motion.duration), since[1]))
    if not on_spans or max(b - a for a, b, _ in on_spans) <= limit:
        return
    moving, still = [], []  # spans of moves that move the TCP; of waits and still moves
    for k, item in enumerate(items):
        t0, t1 = float(spans[k][0]), float(spans[k][1])
        if isinstance(item, Wait):
            still.append((t0, t1, k))
        elif isinstance(item, Move) and t1 > t0:
            if item.kind == "movej":
                i0, i1 = np.searchsorted(motion.t, [t0, t1])
                if i1 <= i0 or float(np.max(motion.speed[i0:i1 + 1])) <= 1e-9:
                    still.append((t0, t1, k))
                    continue
            moving.append((t0, t1))
    moving.sort()
    found: dict = defaultdict(list)  # line -> (dwell duration, item)
    for a, b, on_item in on_spans:
        cursor = a
        pieces = []
        for m0, m1 in moving:
            if m1 <= cursor:
                continue
            if m0 >= b:
                break
            if m0 > cursor:
                pieces.append((cursor, min(m0, b)))
            cursor = max(cursor, m1)
            if cursor >= b:
                break
        if cursor < b:
            pieces.append((cursor, b))
        for p0, p1 in pieces:
            if p1 - p0 <= limit + 1e-9:
                continue
            overlap = [(min(p1, s1) - max(p0, s0), k) for s0, s1, k in still
                       if s0 < p1 and s1 > p0 and items[k].line]
            k = max(overlap, key=lambda x: x[0])[1] if overlap else on_item
            found[items[k].line].append((p1 - p0, k))

    def col(line):
        text = lines[line - 1] if 0 < line <= len(lines) else ""
        return len(text) - len(text.lstrip()) + 1

    for line, dwells in found.items():
        text = (f"the extruder output ({bank} digital out {number}) is on while the TCP stands "
                f"still for {_duration_text(dwells[0][0])} here, longer than the station's "
                f"[extruder] max_dwell_s = {limit:g} s: the paste piles up at one point; switch "
                "the extruder off before waiting"
                + _through_calls(execution, line, [k for _, k in dwells]))
        out.append(Diagnostic(max(line, 1), col(line), "error", text, "extruder-dwell",
                              item=dwells[0][1]))


def _extruder_rules(program, static: Static, execution, station, out: list):
    bank = station.extruder.output
    n = station.extruder.digital_out
    setters = {"standard": {"set_standard_digital_out", "set_digital_out"},
               "configurable": {"set_configurable_digital_out"},
               "tool": {"set_tool_digital_out"}}[bank]
    call = {"standard": "set_standard_digital_out", "configurable": "set_configurable_digital_out",
            "tool": "set_tool_digital_out"}[bank]
    what = f"the extruder output ({bank} digital out {n})"
    fix = f"switch it off first with {call}({n}, False)"
    where = {"end": "when the program ends here", "halt": "at this 'halt'",
             "return": "at this 'return' from the program"}
    flow = _Flow(program, static.functions, setters, n)
    exits = flow.run(static.main, static.first_level)
    reached = None
    if execution is not None:
        e = execution.exit
        reached = (e.line, e.col)
        if e.outputs.get((EXTRUDER_EVENTS[bank], n), False):
            out.append(Diagnostic(e.line, e.col, "error", f"{what} is still on {where[e.kind]}: "
                                                          f"{fix}", "extruder-on-exit"))
    for (line, col), (kind, states) in sorted(exits.items()):
        if (line, col) == reached or True not in states:
            continue
        if states == frozenset({True}):
            out.append(Diagnostic(line, col, "error", f"{what} is on {where[kind]} on every "
                                                      f"path that reaches it: {fix}",
                                  "extruder-on-exit"))
        else:
            out.append(Diagnostic(line, col, "warning", f"{what} may be on {where[kind]} "
                                                        f"(on some paths): {fix}",
                                  "extruder-on-exit"))


def check_station_rules(program, static, station, filename, lines, out):
    execution = None
    cut = False  # the run stopped at the interpreter's limits: what it did is checked
    skipped = None
    if any(d.severity == "error" for d in out):
        skipped = "the errors above come first"
    if skipped is None:
        try:
            execution = interpret.run(program, station=station, filename=filename)
        except interpret.Unsupported as exc:
            out.append(Diagnostic(exc.line, exc.col, "warning",
                                  f"value rules (workspace, speeds, blends, extruder dwell) "
                                  f"skipped: {exc.reason}; the program is not checked in "
                                  "full", "skipped"))
        except interpret.TooLong as exc:
            execution, cut = exc.partial, True
            out.append(Diagnostic(exc.line, exc.col, "warning",
                                  f"value rules (workspace, speeds, blends, extruder dwell) "
                                  f"checked only up to here: {exc.reason}; the program is "
                                  "not checked in full", "incomplete"))
        except interpret.ProgramError as exc:
            out.append(Diagnostic(exc.line, exc.col, "error", exc.reason, "runtime"))
    else:
        out.append(Diagnostic(program.end_line, program.end_col, "note",
                              f"value rules (workspace, speeds, blends, extruder on the path "
                              f"run) skipped: {skipped}", "skipped"))
    if not any(d.rule == "syntax" for d in out):
        _extruder_rules(program, static, None if cut else execution, station, out)
    if execution is None:
        return
    _values(program, execution, station, lines, out)
    try:
        motion = interpret.time_execution(execution, station=station, filename=filename,
                                          sampling="timing", max_samples=None)
    except interpret.TooLong as exc:
        text = lines[exc.line - 1] if 0 < exc.line <= len(lines) else ""
        out.append(Diagnostic(exc.line, len(text) - len(text.lstrip()) + 1, "warning",
                              f"the program's timing (movej TCP speeds, extruder dwell) was "
                              f"not checked: {exc.reason}; the program is not checked in "
                              "full", "incomplete"))
        return
    except CrackfillError as exc:
        out.append(Diagnostic(1, 1, "error", f"timing the program failed: {exc}", "runtime"))
        return
    _simulated_speed(execution, motion, station, lines, out)
    _dwell(execution, motion, station, lines, out)
