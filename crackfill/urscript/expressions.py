"""The expressions of the URScript interpreter, as a mixin of
:class:`crackfill.urscript.interpret._Interpreter` (as :mod:`crackfill.urscript.calls` holds
its built-ins): each ``e_NAME(node, frame)`` evaluates one kind of expression node (literals,
names, lists and poses, indexing, ``m[i, j]``, unary and binary operators, calls of user
functions and built-ins), with the value checks that statements and built-ins share
(``truth``, ``boolean``, ``number``, ``index_of``, ``bind``)."""

from __future__ import annotations

from crackfill.errors import CrackfillError
from crackfill.urscript import syntax as ast
from crackfill.urscript.execution import ProgramError, Unsupported
from crackfill.urscript.values import Pose, is_matrix, kind_of

__all__ = ["Expressions"]


# Built-ins accepted with no effect on the simulated timeline (set-up calls PolyScope and
# people put at the start of programs). Checked for their argument count only.
_NO_EFFECT = frozenset({
    "set_target_payload", "set_payload", "set_payload_mass", "set_payload_cog", "set_gravity",
    "set_tool_voltage", "set_tool_communication", "set_tool_output_mode",
    "set_tool_digital_output_mode", "set_standard_analog_input_domain",
    "set_tool_analog_input_domain", "set_analog_outputdomain", "set_input_actions_to_default",
    "set_safety_mode_transition_hardness", "set_gp_boolean_input_action",
    "set_standard_digital_input_action", "set_configurable_digital_input_action",
    "set_tool_digital_input_action", "set_analog_inputrange",
    "set_runstate_standard_digital_output_to_value", "set_runstate_standard_analog_output_to_value",
    "set_runstate_configurable_digital_output_to_value",
    "set_runstate_tool_digital_output_to_value", "set_runstate_gp_boolean_output_to_value",
})

# Reasons for refusing some well-known built-ins (others get a generic reason).
_REFUSED = {
    "popup": "it waits for an operator",
    "random": "its value differs on every run",
    "servoj": "servo control is driven in real time",
    "speedj": "speed control is driven in real time",
    "speedl": "speed control is driven in real time",
    "movec": "circular moves are not modelled by crackfill.motion",
    "force_mode": "force control depends on contact",
    "socket_open": "it talks to another machine",
}


class Expressions:
    """The expressions of :class:`crackfill.urscript.interpret._Interpreter` (it supplies
    ``error``, ``refuse``, ``lookup``, ``call_user``, ``functions`` and ``builtins``)."""

    # ------------------------------------------------------------------ expressions
    def eval(self, node, frame):
        method = self.EXPRESSIONS.get(type(node))
        if method is None:  # pragma: no cover - every expression type is listed
            self.refuse(node, type(node).__name__)
        return method(self, node, frame)

    def e_num(self, node, frame):
        return node.value

    def e_name(self, node, frame):
        return self.lookup(node, frame)

    def e_list(self, node, frame):
        return [self.eval(item, frame) for item in node.items]

    def e_pose(self, node, frame):
        values = []
        for item in node.items:
            if type(item) is ast.Num:
                values.append(item.value)
            else:
                values.append(self.number(item, self.eval(item, frame), "a pose value"))
        return Pose(values)

    def e_index(self, node, frame):
        container = self.eval(node.obj, frame)
        if not isinstance(container, (list, Pose, str)):
            self.error(node, f"cannot index {kind_of(container)}")
        return container[self.index_of(node, container, self.eval(node.index, frame))]

    def e_element(self, node, frame):
        matrix = self.eval(node.obj, frame)
        row = self.matrix_row(node, matrix, self.eval(node.i, frame))
        return row[self.index_of(node, row, self.eval(node.j, frame))]

    def matrix_row(self, node, matrix, i) -> list:
        """Row ``i`` of a matrix (a list of lists) for ``m[i, j]``."""
        if not (isinstance(matrix, list) and matrix and all(isinstance(r, list) for r in matrix)):
            self.error(node, f"'[i, j]' needs a matrix (a list of lists), got {kind_of(matrix)}")
        return matrix[self.index_of(node, matrix, i)]

    def e_attr(self, node, frame):
        self.refuse(node, f"member access '.{node.name}'", "structs and RPC objects")

    def e_run(self, node, frame):
        self.refuse(node, f"'run {node.name}()'", "threads run beside the program")

    def e_unary(self, node, frame):
        value = self.eval(node.operand, frame)
        if node.op == "not":
            return not self.boolean(node.operand, value)
        if is_matrix(value):
            self.refuse(node, f"matrix arithmetic (unary '{node.op}' on a matrix)")
        if isinstance(value, list):
            return [self.unary_number(node, v) for v in value]
        return self.unary_number(node, value)

    def unary_number(self, node, value):
        value = self.number(node, value, f"the operand of unary '{node.op}'")
        return -value if node.op == "-" else value

    def e_binary(self, node, frame):
        op = node.op
        if op in ("and", "or"):
            left = self.boolean(node.left, self.eval(node.left, frame))
            if op == "and" and not left:
                return False
            if op == "or" and left:
                return True
            return self.boolean(node.right, self.eval(node.right, frame))
        left = self.eval(node.left, frame)
        right = self.eval(node.right, frame)
        if op == "xor":
            return self.boolean(node.left, left) != self.boolean(node.right, right)
        if op in ("==", "!="):
            if isinstance(left, (Pose, list)) or isinstance(right, (Pose, list)):
                self.refuse(node, f"comparing {kind_of(left)} and {kind_of(right)} with '{op}'")
            equal = left == right
            return equal if op == "==" else not equal
        if op in ("<", ">", "<=", ">="):
            a = self.number(node.left, left, f"the left of '{op}'")
            b = self.number(node.right, right, f"the right of '{op}'")
            return {"<": a < b, ">": a > b, "<=": a <= b, ">=": a >= b}[op]
        if isinstance(left, Pose) or isinstance(right, Pose):
            self.refuse(node, f"'{op}' on a pose", "use pose_add / pose_trans")
        if is_matrix(left) or is_matrix(right):
            self.refuse(node, f"matrix arithmetic ('{op}' on {kind_of(left)} and {kind_of(right)})",
                        "the interpreter does not model matrix products")
        if isinstance(left, list) or isinstance(right, list):
            return self.elementwise(node, op, left, right)
        return self.arith(node, op, left, right)

    def elementwise(self, node, op, left, right):
        if isinstance(left, list) and isinstance(right, list):
            if len(left) != len(right):
                self.error(node, f"'{op}' on lists of different lengths ({len(left)} and "
                                 f"{len(right)})")
            return [self.arith(node, op, a, b) for a, b in zip(left, right)]
        if isinstance(left, list):
            return [self.arith(node, op, a, right) for a in left]
        return [self.arith(node, op, left, b) for b in right]

    def arith(self, node, op, a, b):
        a = self.number(node.left, a, f"the left of '{op}'")
        b = self.number(node.right, b, f"the right of '{op}'")
        if op == "+":
            return a + b
        if op == "-":
            return a - b
        if op == "*":
            return a * b
        if b == 0:
            self.error(node, f"division by zero ('{op}')")
        if op == "/":
            if isinstance(a, int) and isinstance(b, int) and a % b:
                self.refuse(node, f"'{a} / {b}' on two ints",
                            "write one operand as a float, e.g. 5 / 2.0")
            return a / b
        if a < 0 or b < 0:
            self.refuse(node, "'%' on a negative number")
        return a % b

    def e_call(self, node: ast.Call, frame):
        name = node.name
        if name is None:
            self.refuse(node, "a method call (obj.m(...))", "structs and RPC objects")
        func = self.functions.get(name)
        if func is not None:
            if func.kind != "def":
                self.error(node, f"'{name}' is a {func.kind}, not a function")
            return self.call_user(func, node, frame)
        builtin = self.builtins.get(name)
        if builtin is not None:
            args = [self.eval(a, frame) for a in node.args]
            kwargs = {k.name: self.eval(k.value, frame) for k in node.keywords}
            try:
                return builtin(node, args, kwargs)
            except (ProgramError, Unsupported):
                raise
            except CrackfillError as exc:  # from kinematics: an unreachable target
                self.error(node, str(exc))
        if name in _NO_EFFECT:
            return None
        from crackfill.urscript.builtins import builtin_table

        if name in builtin_table():
            why = _REFUSED.get(name, "not modelled by the interpreter")
            self.refuse(node, f"the built-in '{name}'", why)
        self.error(node, f"unknown function '{name}'")

    EXPRESSIONS = {
        ast.Num: e_num, ast.Str: e_num, ast.Bool: e_num, ast.Name: e_name,
        ast.ListLit: e_list, ast.PoseLit: e_pose, ast.Index: e_index, ast.Attr: e_attr,
        ast.Run: e_run, ast.Unary: e_unary, ast.Binary: e_binary, ast.Call: e_call,
        ast.Element: e_element,
    }

    # ------------------------------------------------------------------ value helpers
    def truth(self, node, frame) -> bool:
        return self.boolean(node, self.eval(node, frame))

    def boolean(self, node, value) -> bool:
        if isinstance(value, bool):
            return value
        self.error(node, f"expected True or False, got {kind_of(value)}")

    def number(self, node, value, what: str):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.error(node, f"{what} must be a number, got {kind_of(value)}")
        return value

    def index_of(self, node, container, index) -> int:
        if isinstance(index, float) and index.is_integer():
            index = int(index)
        if isinstance(index, bool) or not isinstance(index, int):
            self.error(node, f"an index must be an integer, got {kind_of(index)}")
        if not 0 <= index < len(container):
            self.error(node, f"index {index} is out of range for {kind_of(container)} of "
                             f"{len(container)}")
        return index

    def bind(self, node, name: str, args, kwargs, defaults: dict) -> list:
        """Arguments of built-in ``name`` in the order of ``defaults`` (param -> default;
        ``...`` for a required one)."""
        params = list(defaults)
        if len(args) > len(params):
            self.error(node, f"'{name}' takes at most {len(params)} argument(s) "
                             f"({', '.join(params)}), got {len(args)}")
        values = dict(zip(params, args))
        for key, value in kwargs.items():
            if key not in defaults:
                self.error(node, f"'{name}' has no parameter '{key}' "
                                 f"(parameters: {', '.join(params)})")
            if key in values:
                self.error(node, f"'{name}' got two values for '{key}'")
            values[key] = value
        out = []
        for p, default in defaults.items():
            if p not in values:
                if default is ...:
                    self.error(node, f"'{name}' needs its argument '{p}'")
                values[p] = default
            out.append(values[p])
        return out
