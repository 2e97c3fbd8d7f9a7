"""A small interpreter for the IEC 61131-3 ST subset that plc_logic.generate emits, over blark's
parse tree: integer types with two's-complement wrap-around, IF/FOR/WHILE/EXIT, structs, arrays,
FUNCTIONs with VAR_IN_OUT arrays and a FUNCTION_BLOCK instance kept between calls. It lets the
tests run the generated ST itself, scan by scan, beside the Python reference function block.
"""
from __future__ import annotations

import re
from typing import Any

from blark import transform as tf
from blark.parse import parse_source_code

INT_TYPES = {"SINT": (8, True), "USINT": (8, False), "BYTE": (8, False), "INT": (16, True),
             "UINT": (16, False), "WORD": (16, False), "DINT": (32, True), "UDINT": (32, False),
             "DWORD": (32, False)}
CONV = re.compile(r"^([A-Z]+)_TO_([A-Z]+)$")


class Exit(Exception):
    pass


def wrap(v: int, t: str | None) -> int:
    if t is None or t == "BOOL":
        return v
    bits, signed = INT_TYPES[t]
    v &= (1 << bits) - 1
    return v - (1 << bits) if signed and v >> (bits - 1) else v


def parse(text: str) -> tf.SourceCode:
    result = parse_source_code(text)
    if result.exception is not None:
        raise result.exception
    return result.transform()


def _name(x) -> str:
    return str(x.name if hasattr(x, "name") else x).lower()


def _type_of(init) -> Any:
    """A type descriptor: 'UDINT', ('ARRAY', lo, hi, elem), or ('STRUCT', name)."""
    spec = getattr(init, "spec", None)
    if isinstance(spec, tf.ArraySpecification):
        (sub,) = spec.subranges
        elem = spec.type
        elem_name = str(getattr(elem, "type_name", elem)).upper()
        return ("ARRAY", int(str(sub.start.value)), int(str(sub.stop.value)), elem_name)
    if spec is None:
        spec = init
    t = getattr(spec, "type", None) or getattr(spec, "type_name", None) or spec
    return str(getattr(t, "type_name", t)).upper()


class Program:
    """The POUs of one ST source."""

    def __init__(self, source: tf.SourceCode):
        self.structs: dict[str, dict[str, str]] = {}
        self.aliases: dict[str, Any] = {}  # named array types
        self.functions: dict[str, tf.Function] = {}
        self.blocks: dict[str, tf.FunctionBlock] = {}
        for item in source.items:
            if isinstance(item, tf.DataTypeDeclaration) and isinstance(item.declaration, tf.ArrayTypeDeclaration):
                self.aliases[str(item.declaration.name).upper()] = _type_of(item.declaration.init)
            elif isinstance(item, tf.DataTypeDeclaration):
                decl = item.declaration
                fields = {}
                for el in decl.declarations:
                    for v in el.variables:
                        fields[_name(v.variable)] = _type_of(el.init)
                self.structs[str(decl.name).upper()] = fields
            elif isinstance(item, tf.Function):
                self.functions[str(item.name).lower()] = item
            elif isinstance(item, tf.FunctionBlock):
                self.blocks[str(item.name).lower()] = item

    # --- storage ----------------------------------------------------------------------------
    def default(self, t):
        if isinstance(t, tuple):
            _, lo, hi, elem = t
            assert lo == 0
            return [self.default(elem) for _ in range(hi - lo + 1)]
        if t in self.structs:
            return {f: self.default(ft) for f, ft in self.structs[t].items()}
        return False if t == "BOOL" else 0

    def declare(self, declarations, frame: dict, types: dict, sections: tuple[type, ...] | None = None) -> list[str]:
        names = []
        for block in declarations:
            if sections is not None and not isinstance(block, sections):
                continue
            for item in block.items:
                t = _type_of(item.init)
                t = self.aliases.get(t, t) if isinstance(t, str) else t
                for v in item.variables:
                    name = _name(v.variable)
                    assert name not in types, f"{name} declared twice (ST names are case-insensitive)"
                    types[name] = t
                    value = getattr(item.init, "value", None)
                    frame[name] = self.default(t) if value is None else wrap(self.literal(value), t)
                    names.append(name)
        return names

    @staticmethod
    def literal(node) -> int:
        if isinstance(node, tf.Boolean):
            return str(node.value).upper() == "TRUE"
        if isinstance(node, tf.Integer):
            return int(str(node.value).replace("_", ""), node.base)
        raise TypeError(f"not a literal: {node}")

    # --- execution ----------------------------------------------------------------------------
    def run(self, statements, env) -> None:
        for s in statements.statements:
            self.stmt(s, env)

    def stmt(self, s, env) -> None:
        if isinstance(s, tf.AssignmentStatement):
            (target,) = s.variables
            container, key, t = self.lvalue(target, env)
            value, _ = self.expr(s.expression, env)
            container[key] = bool(value) if t == "BOOL" else wrap(value, t)
        elif isinstance(s, tf.IfStatement):
            if self.expr(s.if_expression, env)[0]:
                return self.run(s.statements, env)
            for clause in s.else_ifs:
                if self.expr(clause.if_expression, env)[0]:
                    return self.run(clause.statements, env)
            if s.else_clause is not None:
                self.run(s.else_clause.statements, env)
        elif isinstance(s, tf.ForStatement):
            container, key, t = self.lvalue(s.control, env)
            lo, hi = self.expr(s.from_, env)[0], self.expr(s.to, env)[0]
            assert s.step is None
            container[key] = lo
            try:
                while container[key] <= hi:
                    self.run(s.statements, env)
                    container[key] = wrap(container[key] + 1, t)
            except Exit:
                pass
        elif isinstance(s, tf.WhileStatement):
            try:
                while self.expr(s.expression, env)[0]:
                    self.run(s.statements, env)
            except Exit:
                pass
        elif isinstance(s, tf.ExitStatement):
            raise Exit
        elif isinstance(s, tf.FunctionCallStatement):
            self.call(s, env)
        else:
            raise NotImplementedError(type(s).__name__)

    def lvalue(self, var, env):
        frame, types = env
        if isinstance(var, tf.SimpleVariable):
            name = _name(var)
            return frame, name, types[name]
        name = _name(var.name)
        container, key, t = frame, name, types[name]
        for el in var.elements:
            container = container[key]
            if isinstance(el, tf.SubscriptList):
                (sub,) = el.subscripts
                key = self.expr(sub, env)[0] - t[1]
                if not 0 <= key <= t[2] - t[1]:
                    raise IndexError(f"{var}: index {key} outside {t[1]}..{t[2]}")
                t = t[3]
            else:
                key = _name(el.field)
                t = self.structs[t][key]
        return container, key, t

    def expr(self, e, env) -> tuple[Any, str | None]:
        if isinstance(e, (tf.SimpleVariable, tf.MultiElementVariable)):
            container, key, t = self.lvalue(e, env)
            return container[key], t
        if isinstance(e, (tf.Integer, tf.Boolean)):
            return self.literal(e), ("BOOL" if isinstance(e, tf.Boolean) else None)
        if isinstance(e, tf.ParenthesizedExpression):
            return self.expr(e.expr, env)
        if isinstance(e, tf.UnaryOperation):
            v, t = self.expr(e.expr, env)
            op = str(e.op).upper()
            if op == "NOT":
                return (not v, "BOOL") if t == "BOOL" else (wrap(~v, t), t)
            if op == "-":
                return wrap(-v, t), t
            raise NotImplementedError(op)
        if isinstance(e, tf.BinaryOperation):
            return self.binary(str(e.op).upper(), e.left, e.right, env)
        if isinstance(e, tf.FunctionCall):
            return self.call(e, env)
        raise NotImplementedError(type(e).__name__)

    def binary(self, op, left, right, env):
        a, ta = self.expr(left, env)
        if op in ("AND", "OR") and ta == "BOOL":  # ST evaluates both sides; no side effects here
            b, _ = self.expr(right, env)
            return (bool(a and b) if op == "AND" else bool(a or b)), "BOOL"
        b, tb = self.expr(right, env)
        t = ta or tb
        if op in ("=", "<>", "<", ">", "<=", ">="):
            return {"=": a == b, "<>": a != b, "<": a < b, ">": a > b, "<=": a <= b, ">=": a >= b}[op], "BOOL"
        if op == "+":
            return wrap(a + b, t), t
        if op == "-":
            return wrap(a - b, t), t
        if op == "*":
            return wrap(a * b, t), t
        if op == "MOD":
            return wrap(abs(a) % abs(b) * (1 if a >= 0 else -1), t), t
        if op in ("AND", "OR", "XOR"):
            v = {"AND": a & b, "OR": a | b, "XOR": a ^ b}[op]
            return wrap(v, t), t
        raise NotImplementedError(op)

    def call(self, node, env):
        name = _name(node.name)
        args = node.parameters
        m = CONV.match(name.upper())
        if m:
            (arg,) = args
            v, _ = self.expr(arg.value, env)
            return wrap(int(v), m.group(2)), m.group(2)
        if name in ("shl", "shr"):
            (v, t), (n, _) = self.expr(args[0].value, env), self.expr(args[1].value, env)
            bits = INT_TYPES[t][0]
            return ((v << n) & ((1 << bits) - 1) if name == "shl" else v >> n), t
        fn = self.functions[name]
        frame: dict = {}
        types: dict = {}
        self.declare(fn.declarations, frame, types)
        ret = str(getattr(fn.return_type, "type", fn.return_type)).upper()
        frame[name], types[name] = self.default(ret), ret
        inputs = [n for n in types if n != name]
        for pos, a in enumerate(args):
            pname = inputs[pos] if a.name is None else _name(a.name)  # a non-formal call: in order
            if types[pname] in INT_TYPES or types[pname] == "BOOL":
                v, _ = self.expr(a.value, env)
                frame[pname] = wrap(v, types[pname])
            else:  # VAR_IN_OUT array: by reference
                container, key, _ = self.lvalue(a.value, env)
                frame[pname] = container[key]
        self.run(fn.body, (frame, types))
        return frame[name], ret


class BlockInstance:
    """One FUNCTION_BLOCK instance: statics and outputs persist between calls."""

    def __init__(self, program: Program, name: str):
        self.program = program
        self.block = program.blocks[name.lower()]
        self.frame: dict = {}
        self.types: dict = {}
        self.temps = program.declare(self.block.declarations, self.frame, self.types,
                                     (tf.TemporaryVariableDeclarations,))
        program.declare(self.block.declarations, self.frame, self.types,
                        tuple(t for t in (tf.InputDeclarations, tf.OutputDeclarations, tf.VariableDeclarations,
                                          tf.InputOutputDeclarations)))

    def __call__(self, **inputs) -> dict:
        for name in self.temps:
            self.frame[name] = self.program.default(self.types[name])
        for k, v in inputs.items():
            key = k.lower()
            self.frame[key] = v if isinstance(v, list) else wrap(v, self.types[key])
        self.program.run(self.block.body, (self.frame, self.types))
        return self.frame
