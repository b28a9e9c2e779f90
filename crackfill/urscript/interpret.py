"""Run a URScript program and list what the robot would do: moves, waits and I/O events.

:func:`execute` walks the syntax tree of :mod:`crackfill.urscript.parser` and returns the
items of :mod:`crackfill.motion` (``Move``, ``Wait``, ``Event``) in program order;
:func:`interpret` times them with ``crackfill.motion.run_motion`` and returns the
:class:`~crackfill.trajectory.Trajectory` (TCP samples and the extruder's on/off timeline)
with the ``Motion``: a sample every 2 ms while the robot moves, the first and last tick of
each wait.

The interpretable subset
------------------------
What crackfill writes, and ordinary programs of the same kind: assignments, ``global`` /
``local``, numbers, booleans, strings, lists and poses with indexing (``x[i]``, ``p[2] =``),
arithmetic (``+ - * / %``, element-wise on lists of numbers), comparisons, ``and or xor
not``, ``if``/``elif``/``else``, ``while`` with ``break``/``continue``, user functions with
parameters, defaults, keyword arguments and ``return``, ``halt``, labels and critical
sections (no effect), and these built-ins:

* motion: ``movel``, ``movep`` (pose, or joint list turned into a pose by forward
  kinematics), ``movej`` (joint list, or pose through inverse kinematics nearest the current
  joints), ``sleep``, ``sync`` (one 2 ms step);
* I/O: ``set_standard_digital_out`` -> ``Event("digital_out", (n, b))``,
  ``set_configurable_digital_out`` / ``set_tool_digital_out`` -> ``Event
  ("configurable_digital_out" / "tool_digital_out", (n, b))``,
  ``set_standard_analog_out`` -> ``Event("analog_out", (n, f))``, ``textmsg`` ->
  ``Event("textmsg", text)``;
* set-up: ``set_tcp`` (the TCP that ``movel``/``movep`` targets refer to), payload, gravity,
  tool voltage and I/O-configuration calls (accepted, no effect on the timeline);
* values: ``pose_trans``, ``pose_inv``, ``pose_add``, ``interpolate_pose``, ``point_dist``,
  ``get_forward_kin``, ``get_inverse_kin``, ``get_actual_tcp_pose`` /
  ``get_target_tcp_pose`` / ``get_actual_joint_positions`` / ``get_target_joint_positions``
  (after a move that stops, never after a blended one), ``sin cos tan asin acos atan atan2
  sqrt pow log floor ceil d2r r2d norm length get_list_length to_str str_cat``.

Anything else raises :class:`Unsupported` (a :class:`~crackfill.errors.CrackfillError`)
naming the construct and its line: threads (``thread``/``run``/``join``/``kill``), ``sec``
inside a program, ``popup``, sockets, force mode, ``servoj``/``speedl``..., moves with a
time ``t``, ``random``, struct and method calls, arithmetic on poses and on matrices
(``M * 2.0``, ``M * N``: the elements ``m[i, j]`` are read and assigned), and ``int / int`` or
``%`` on negative numbers (whose URScript result this module does not claim to know).
A ``while True`` loop with no way out is refused as well. A run that passes
:data:`MAX_STEPS` statements or :data:`MAX_ITEMS` moves, waits and events (a program too
long to interpret in full, or one that does not end) raises :class:`TooLong`, as does a
timing that needs more than :data:`MAX_SAMPLES` samples.
Errors the robot would also raise (an unknown variable, an index out of range, an
unreachable ``movej`` pose, a digital output number out of range) raise a plain
CrackfillError with ``FILE:LINE:COL:``.

Scope follows the URScript manual: variables at the first level of the program (its
``def`` body, or the top level of a file) are global; in a function, a name declared
``global`` or already a global is global unless declared ``local``, otherwise local.
Lists are values: assignment and argument passing copy them.

Layout: this module runs the statements and times the result; :mod:`.expressions`
evaluates the expressions, :mod:`.calls` runs the built-ins, :mod:`.values` holds the
values and :mod:`.execution` the results and errors (exported here).
"""

from __future__ import annotations

import math

import numpy as np

from crackfill import motion
from crackfill.errors import CrackfillError
from crackfill.urscript import syntax as ast
from crackfill.urscript.calls import STEP_TIME, BuiltinCalls
from crackfill.urscript.execution import Execution, Exit, ProgramError, TooLong, Unsupported
from crackfill.urscript.expressions import Expressions
from crackfill.urscript.parser import parse
from crackfill.urscript.values import Pose, kind_of

__all__ = ["Unsupported", "ProgramError", "TooLong", "Exit", "Execution", "MAX_STEPS",
           "STEP_TIME", "MAX_ITEMS", "MAX_SAMPLES", "run", "execute", "interpret",
           "start_of", "time_execution", "EXTRUDER_EVENTS"]

#: Statements executed before a program is taken to run for ever.
MAX_STEPS = 1_000_000

#: Moves, waits and events before a program is taken to run for ever.
MAX_ITEMS = 200_000

#: Most TCP samples :func:`interpret` keeps (one every 2 ms while the robot moves; a wait
#: is two): 6,000 s of motion, about 300 MB at most. Timing for ``check`` keeps far fewer
#: (``sampling="timing"`` of crackfill.motion) and has no such limit.
MAX_SAMPLES = 3_000_000

#: Event name of the digital output bank an extruder may use (station.extruder.output).
EXTRUDER_EVENTS = {"standard": "digital_out", "configurable": "configurable_digital_out",
                   "tool": "tool_digital_out"}


class _Break(Exception):
    pass


class _Continue(Exception):
    pass


class _Return(Exception):
    def __init__(self, value, node):
        self.value, self.node = value, node


class _Halt(Exception):
    def __init__(self, node):
        self.node = node


class _Frame:
    __slots__ = ("locals", "globals_declared", "locals_declared", "is_main", "func")

    def __init__(self, is_main: bool, func: ast.FuncDef | None):
        self.locals: dict = {}
        self.globals_declared: set = set()
        self.locals_declared: set = set()
        self.is_main = is_main
        self.func = func



class _Interpreter(Expressions, BuiltinCalls):
    def __init__(self, program: ast.Program, *, station, filename: str, max_steps: int,
                 max_items: int | None = None):
        self.program = program
        self.station = station
        self.filename = filename
        self.max_steps = max_steps
        self.max_items = MAX_ITEMS if max_items is None else max_items
        self.steps = 0
        self.motion = motion
        self.items: list = []
        self.globals: dict = {}
        self.functions: dict[str, ast.FuncDef] = {}
        self.outputs: dict = {}
        self.T_flange_tcp: np.ndarray | None = None
        self.tcp_line = 0
        self.tcp_used = False  # a move has been issued with the current TCP
        self.q_known = np.asarray(station.robot.home, dtype=float)
        self.pending_T: np.ndarray | None = None  # last Cartesian target, joints not solved
        self.last_r: float | None = None  # blend of the last move; None before any move
        self.q_before: dict = {}
        self.first_motion_is_movej = False
        self.loop_line = 0
        self.calls: list = []  # lines of the user-function calls running now, outermost first
        self.call_lines: list = []  # per item: calls[0] when it was issued, else 0
        for node in _function_defs(program.body):
            self.functions.setdefault(node.name, node)
        self.builtins = {
            "movel": self.b_movel, "movep": self.b_movep, "movej": self.b_movej,
            "sleep": self.b_sleep, "sync": self.b_sync,
            "set_standard_digital_out": self.b_digital_out("digital_out", 7),
            "set_digital_out": self.b_digital_out("digital_out", 7),
            "set_configurable_digital_out": self.b_digital_out("configurable_digital_out", 7),
            "set_tool_digital_out": self.b_digital_out("tool_digital_out", 1),
            "set_standard_analog_out": self.b_analog_out,
            "set_analog_out": self.b_analog_out,
            "set_tcp": self.b_set_tcp, "textmsg": self.b_textmsg,
            "pose_trans": self.b_pose_trans, "pose_inv": self.b_pose_inv,
            "pose_add": self.b_pose_add, "interpolate_pose": self.b_interpolate_pose,
            "point_dist": self.b_point_dist, "get_forward_kin": self.b_forward_kin,
            "get_inverse_kin": self.b_inverse_kin,
            "get_actual_tcp_pose": self.b_tcp_pose, "get_target_tcp_pose": self.b_tcp_pose,
            "get_actual_joint_positions": self.b_joints,
            "get_target_joint_positions": self.b_joints,
            "sin": self.math1(math.sin), "cos": self.math1(math.cos),
            "tan": self.math1(math.tan), "asin": self.math1(math.asin),
            "acos": self.math1(math.acos), "atan": self.math1(math.atan),
            "sqrt": self.math1(math.sqrt), "floor": self.math1(math.floor),
            "ceil": self.math1(math.ceil), "d2r": self.math1(math.radians, "d"),
            "r2d": self.math1(math.degrees, "r"),
            "atan2": self.b_atan2, "pow": self.b_pow, "log": self.b_log, "norm": self.b_norm,
            "length": self.b_length, "get_list_length": self.b_length,
            "to_str": self.b_to_str, "str_cat": self.b_str_cat,
        }

    # ------------------------------------------------------------------ errors
    def where(self, node) -> str:
        return f"{self.filename}:{node.line}:{node.col}"

    def error(self, node, message: str):
        if self.calls and self.calls[0] != node.line:
            message += f" (in the call at line {self.calls[0]})"
        raise ProgramError(self.filename, node.line, node.col, message)

    def issue(self, item):
        """Append a Move, Wait or Event, with the outermost call that issued it."""
        self.items.append(item)
        self.call_lines.append(self.calls[0] if self.calls else 0)

    def refuse(self, node, construct: str, why: str = ""):
        raise Unsupported(self.filename, node.line, node.col, construct, why)

    # ------------------------------------------------------------------ program
    def run(self) -> Execution:
        # The program is the file's one def/sec without parameters (socket form), else the
        # file's top-level statements (pendant form: definitions and a call).
        body = [s for s in self.program.body if not isinstance(s, ast.Label)]
        main = body[0] if len(body) == 1 and isinstance(body[0], ast.FuncDef) else None
        if main is not None and main.kind == "thread":
            self.refuse(main, "a file holding only a thread")
        if main is not None and main.params:
            main = None
        frame = _Frame(is_main=True, func=main)
        frame.locals = self.globals
        try:
            if main is not None:
                self.block(main.body, frame)
                exit_ = Exit("end", main.end_line, main.end_col, dict(self.outputs))
            else:
                self.block(self.program.body, frame)
                exit_ = Exit("end", self.program.end_line, self.program.end_col,
                             dict(self.outputs))
        except _Halt as h:
            exit_ = Exit("halt", h.node.line, h.node.col, dict(self.outputs))
        except _Return as r:
            exit_ = Exit("return", r.node.line, r.node.col, dict(self.outputs))
        except (_Break, _Continue):  # pragma: no cover - the checker reports these first
            raise CrackfillError(f"{self.filename}: 'break' or 'continue' outside a loop")
        except ProgramError as exc:
            exc.partial = Execution(tuple(self.items),
                                    Exit("cut", exc.line, exc.col, dict(self.outputs)),
                                    self.T_flange_tcp, self.tcp_line, dict(self.q_before),
                                    self.first_motion_is_movej, tuple(self.call_lines))
            raise
        return Execution(tuple(self.items), exit_, self.T_flange_tcp, self.tcp_line,
                         self.q_before, self.first_motion_is_movej, tuple(self.call_lines))

    # ------------------------------------------------------------------ statements
    def block(self, body, frame: _Frame):
        for stmt in body:
            self.steps += 1
            if self.steps > self.max_steps or len(self.items) > self.max_items:
                ran = (f"the run was stopped here after {self.steps:,} statements and "
                       f"{len(self.items):,} moves, waits and events (the interpreter's "
                       f"limits: {self.max_steps:,} and {self.max_items:,})")
                if self.loop_line:
                    why = (f"{ran}, in the while at line {self.loop_line}: the program is too "
                           "long to interpret in full, or that loop does not end")
                else:
                    why = f"{ran}: the program is too long to interpret in full"
                partial = Execution(tuple(self.items),
                                    Exit("cut", stmt.line, stmt.col, dict(self.outputs)),
                                    self.T_flange_tcp, self.tcp_line, dict(self.q_before),
                                    self.first_motion_is_movej, tuple(self.call_lines))
                raise TooLong(self.filename, stmt.line, stmt.col, why, partial)
            method = self.STATEMENTS.get(type(stmt))
            if method is None:  # pragma: no cover - every statement type is listed
                self.refuse(stmt, type(stmt).__name__)
            method(self, stmt, frame)

    def s_expr(self, stmt: ast.ExprStmt, frame):
        self.eval(stmt.expr, frame)

    def s_assign(self, stmt: ast.Assign, frame):
        value = self.eval(stmt.value, frame)
        if stmt.scope is not None:
            name = stmt.target.id
            if stmt.scope == "global":
                frame.globals_declared.add(name)
                frame.locals_declared.discard(name)
            elif not frame.is_main:  # 'local' at the first level is global (manual)
                frame.locals_declared.add(name)
                frame.globals_declared.discard(name)
        self.store(stmt.target, value, frame)

    def s_declare(self, stmt: ast.Declare, frame):
        frame.globals_declared.add(stmt.name)

    def s_if(self, stmt: ast.If, frame):
        for branch in stmt.branches:
            if self.truth(branch.cond, frame):
                self.block(branch.body, frame)
                return
        if stmt.orelse is not None:
            self.block(stmt.orelse, frame)

    def s_while(self, stmt: ast.While, frame):
        if _never_ends(stmt):
            self.refuse(stmt, "a loop that never ends",
                        "'while True' with no break, return or halt inside")
        outer = self.loop_line
        self.loop_line = stmt.line
        try:
            while self.truth(stmt.cond, frame):
                self.steps += 1
                try:
                    self.block(stmt.body, frame)
                except _Break:
                    break
                except _Continue:
                    continue
        finally:
            self.loop_line = outer

    def s_break(self, stmt, frame):
        raise _Break()

    def s_continue(self, stmt, frame):
        raise _Continue()

    def s_return(self, stmt: ast.Return, frame):
        value = None if stmt.value is None else self.eval(stmt.value, frame)
        raise _Return(value, stmt)

    def s_halt(self, stmt, frame):
        raise _Halt(stmt)

    def s_funcdef(self, stmt: ast.FuncDef, frame):
        if stmt.kind == "sec":
            self.refuse(stmt, "a secondary program ('sec') inside a program")
        # def and thread: definitions only (collected before the run)

    def s_thread_op(self, stmt, frame):
        word = "join" if isinstance(stmt, ast.Join) else "kill"
        self.refuse(stmt, f"'{word}'", "threads run beside the program")

    def s_nothing(self, stmt, frame):
        pass

    STATEMENTS = {
        ast.ExprStmt: s_expr, ast.Assign: s_assign, ast.Declare: s_declare, ast.If: s_if,
        ast.While: s_while, ast.Break: s_break, ast.Continue: s_continue,
        ast.Return: s_return, ast.Halt: s_halt, ast.FuncDef: s_funcdef,
        ast.Join: s_thread_op, ast.Kill: s_thread_op, ast.Label: s_nothing,
        ast.Critical: s_nothing,
    }

    # ------------------------------------------------------------------ variables
    def is_global(self, name: str, frame: _Frame) -> bool:
        if frame.is_main or name in frame.globals_declared:
            return True
        if name in frame.locals_declared or name in frame.locals:
            return False
        return name in self.globals

    def store(self, target, value, frame: _Frame):
        if isinstance(value, list):
            value = list(value)
        if isinstance(target, ast.Name):
            scope = self.globals if self.is_global(target.id, frame) else frame.locals
            scope[target.id] = value
            return
        if isinstance(target, ast.Index):
            container = self.eval(target.obj, frame)
            i = self.index_of(target, container, self.eval(target.index, frame))
            if isinstance(container, list):
                container[i] = value
            elif isinstance(container, Pose):
                items = list(container)
                items[i] = self.number(target, value, "a pose element")
                self.store(target.obj, Pose(items), frame)
            else:
                self.error(target, f"cannot assign an element of {kind_of(container)}")
            return
        if isinstance(target, ast.Element):
            row = self.matrix_row(target, self.eval(target.obj, frame),
                                  self.eval(target.i, frame))
            row[self.index_of(target, row, self.eval(target.j, frame))] = value
            return
        self.refuse(target, "assignment to a member (x.m = ...)")

    def lookup(self, node: ast.Name, frame: _Frame):
        name = node.id
        if not frame.is_main and name in frame.locals:
            return frame.locals[name]
        if name in self.globals and (frame.is_main or name not in frame.locals_declared):
            return self.globals[name]
        if name in self.functions or name in self.builtins:
            self.error(node, f"'{name}' is a function: call it with '{name}(...)'")
        self.error(node, f"variable '{name}' is used before it is assigned")

    # ------------------------------------------------------------------ user functions
    def call_user(self, func: ast.FuncDef, node: ast.Call, frame):
        params = [p.name for p in func.params]
        if len(node.args) > len(params):
            self.error(node, f"'{func.name}' takes {len(params)} argument(s), got "
                             f"{len(node.args)}")
        callee = _Frame(is_main=False, func=func)
        bound = callee.locals
        for p, a in zip(params, node.args):
            bound[p] = self.eval(a, frame)
        for k in node.keywords:
            if k.name not in params:
                self.error(k, f"'{func.name}' has no parameter '{k.name}'")
            if k.name in bound:
                self.error(k, f"'{func.name}' got two values for '{k.name}'")
            bound[k.name] = self.eval(k.value, frame)
        for p in func.params:
            if p.name not in bound:
                if p.default is None:
                    self.error(node, f"'{func.name}' needs its argument '{p.name}'")
                bound[p.name] = self.eval(p.default, callee)
        for key, value in bound.items():
            if isinstance(value, list):
                bound[key] = list(value)
        callee.locals_declared.update(params)
        self.calls.append(node.line)
        try:
            self.block(func.body, callee)
        except _Return as r:
            return r.value
        except (_Break, _Continue):  # pragma: no cover - the checker reports these first
            self.error(node, f"'break' or 'continue' outside a loop in '{func.name}'")
        finally:
            self.calls.pop()
        return None


def _function_defs(body):
    """Every def/sec/thread in ``body``, nested ones included, in source order."""
    out = []
    stack = list(body)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.FuncDef):
            out.append(node)
            stack.extend(node.body)
        elif isinstance(node, ast.If):
            for branch in node.branches:
                stack.extend(branch.body)
            stack.extend(node.orelse or ())
        elif isinstance(node, ast.While):
            stack.extend(node.body)
    return sorted(out, key=lambda f: (f.line, f.col))


def _never_ends(loop: ast.While) -> bool:
    """``while True:`` with no break, return or halt in its body (nested defs aside)."""
    if not (isinstance(loop.cond, ast.Bool) and loop.cond.value):
        return False
    stack = list(loop.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Break, ast.Return, ast.Halt)):
            return False
        if isinstance(node, ast.If):
            for branch in node.branches:
                stack.extend(branch.body)
            stack.extend(node.orelse or ())
        elif isinstance(node, ast.While):
            stack.extend(s for s in node.body if not isinstance(s, ast.Break))
    return True


def _program(program, filename: str) -> ast.Program:
    if isinstance(program, ast.Program):
        return program
    if isinstance(program, str):
        return parse(program, filename=filename)
    raise TypeError(f"expected URScript text or a parsed Program, got {type(program).__name__}")


def run(program, *, station, filename: str = "<script>", max_steps: int = MAX_STEPS,
        max_items: int | None = None) -> Execution:
    """Execute ``program`` (text or :class:`~crackfill.urscript.parser.Program`) on
    ``station`` and return what it did (:class:`Execution`: items, exit, TCP).

    Raises :class:`Unsupported` for a construct outside the subset (module doc),
    :class:`TooLong` past ``max_steps`` statements or ``max_items`` items (default
    :data:`MAX_ITEMS`), and
    CrackfillError for an error the robot would also stop on, all with ``FILE:LINE:COL``.
    """
    program = _program(program, filename)
    return _Interpreter(program, station=station, filename=filename,
                        max_steps=max_steps, max_items=max_items).run()


def execute(program, *, station, filename: str = "<script>") -> list:
    """The ``Move``/``Wait``/``Event`` items of ``program``, in order (see :func:`run`)."""
    return list(run(program, station=station, filename=filename).items)


def start_of(execution: Execution, *, station) -> tuple[np.ndarray, np.ndarray]:
    """Where an execution starts, as :func:`interpret` times it: ``(q_start, T_flange_tcp)``:
    the target of the program's first move when that is a ``movej`` (else the station's
    home), and the program's ``set_tcp`` (else the station's nozzle)."""
    moves = [i for i in execution.items if isinstance(i, motion.Move)]
    q_start = (np.asarray(moves[0].target, dtype=float) if execution.first_motion_is_movej
               else np.asarray(station.robot.home, dtype=float))
    T_flange_tcp = (execution.T_flange_tcp if execution.T_flange_tcp is not None
                    else station.tool.T_flange_tcp)
    return q_start, T_flange_tcp


def time_execution(execution: Execution, *, station, filename: str = "<script>",
                   sampling: str = "moves", max_samples: int | None = MAX_SAMPLES,
                   orientation: bool = False):
    """``crackfill.motion.run_motion`` over an execution's items (start and TCP as in
    :func:`interpret`, :func:`start_of`).

    ``sampling`` is run_motion's: ``"moves"`` (every 2 ms while moving, two samples per
    wait: memory follows the moving time, never the waiting time) or ``"timing"`` (times,
    spans and movej speeds only: memory follows the number of items); ``orientation``
    adds the TCP orientations (the preview poses the tool with them). More than
    ``max_samples`` samples raise :class:`TooLong` naming the line where the limit was
    passed."""
    q_start, T_flange_tcp = start_of(execution, station=station)
    try:
        return motion.run_motion(list(execution.items), q_start=q_start, dh=station.robot.dh,
                                 T_flange_tcp=T_flange_tcp, limits=station.robot.limits,
                                 sampling=sampling, max_samples=max_samples,
                                 orientation=orientation)
    except motion.MotionTooLong as exc:
        line = exc.line or execution.exit.line
        raise TooLong(filename, line, 1, exc.reason) from None


def interpret(text, *, station, filename: str = "<script>"):
    """Run ``text`` and time it: ``(Trajectory, Motion)``.

    The robot starts at ``station.robot.home``, or at the target of the program's first
    move when that is a ``movej`` (where it starts then does not change the program's path).
    The TCP is the program's ``set_tcp`` (the station's nozzle if it sets none); the
    extruder timeline is that of ``station.extruder.digital_out`` on the bank named by
    ``station.extruder.output``. The trajectory has a sample every 2 ms while the robot
    moves and two (the first and last tick) for each wait, where it holds still: memory
    follows the moving time, not the waiting time.

    Raises
    ------
    CrackfillError
        :class:`Unsupported` constructs, errors in the program, unreachable targets,
        :class:`TooLong` for a run or a timing past the limits.
    """
    from crackfill.trajectory import Trajectory

    done = run(text, station=station, filename=filename)
    if not any(isinstance(i, motion.Move) for i in done.items):
        raise CrackfillError(f"{filename}: the program makes no move: nothing to simulate")
    result = time_execution(done, station=station, filename=filename)
    event = EXTRUDER_EVENTS[station.extruder.output]
    switches = [(float(t), bool(e.value[1])) for t, e in result.events
                if e.name == event and e.value[0] == station.extruder.digital_out]
    trajectory = Trajectory(
        t=result.t, P_base_tcp=result.P_base_tcp,
        extruder_t=np.array([t for t, _ in switches], dtype=float),
        extruder_on=np.array([on for _, on in switches], dtype=bool))
    return trajectory, result
