"""PLC sources from the layout: Siemens SCL (TIA Portal external source) and IEC 61131-3 ST.

`python -m plc_logic.generate` rewrites the checked-in plc_logic/generated/ from config/line.toml;
`flexsort plc export --lang scl|st --out DIR` writes them for any configuration.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path
from string import Template

from plc_logic import fb_template as T
from plc_logic.function_block import FBParams
from plc_logic.layout import (FIRE_RECORD, FLAG, MAGIC, PLAN_ENTRY, SLOT, STATUS_BIT, VERSION, Layout,
                              Struct, s7_size)

GENERATED = Path(__file__).resolve().parent / "generated"
FILES = {"scl": "flexsort.scl", "st": "flexsort.st"}
DB, FB, LOG = "FS_Data", "FS_Sorter", "FS_Log"
UDT = {PLAN_ENTRY.name: "FS_PlanEntry", FIRE_RECORD.name: "FS_FireRecord", SLOT.name: "FS_Slot"}


def camel(name: str) -> str:
    return "".join(p[:1].upper() + p[1:] for p in name.split("_"))


def constants(layout: Layout) -> dict[str, str]:
    nf = FLAG["not_fired"]
    return {
        "MAGIC": f"{MAGIC:08X}", "VERSION": str(VERSION), "HASH": f"{layout.layout_hash:08X}",
        "LANES": str(layout.lanes), "LANES_MAX": str(layout.lanes - 1),
        "RING_CAP": str(layout.ring_capacity), "LOG_CAP": str(layout.fire_log_capacity),
        "PEND_CAP": str(layout.pending_capacity), "PEND_MAX": str(layout.pending_capacity - 1),
        "F_WATCHDOG": f"16#{FLAG['watchdog']:04X}", "F_CLAMPED": f"16#{FLAG['clamped']:04X}",
        "F_LATE": f"16#{FLAG['late'] | nf:04X}", "F_SKIP": f"16#{FLAG['watchdog'] | nf:04X}",
        "F_INVALID": f"16#{FLAG['invalid'] | nf:04X}",
        "S_TRIPPED": f"16#{STATUS_BIT['tripped']:04X}", "S_PENDING_FULL": f"16#{STATUS_BIT['pending_full']:04X}",
        "S_RING_ERROR": f"16#{STATUS_BIT['ring_error']:04X}",
    }


_ASSIGN = re.compile(r"^(\s*)(@\w+(?:\[[^\]]+\])?(?:\.\w+)?)\s*:=\s*(.*);$")
_REF = re.compile(r"@(\w+)(?:\[([^\]]+)\])?(?:\.(\w+))?")
_CALL = re.compile(r"^(\s*)CALL Log\((.*)\);$")


class _Lang:
    """Turns template lines into one language."""

    def __init__(self, layout: Layout):
        self.layout = layout
        self.arrays = {"ring": (layout.ring, PLAN_ENTRY), "log": (layout.fire_log, FIRE_RECORD),
                       "valves": (layout.valves, None)}

    def resolve(self, name: str, index: str | None, member: str | None):
        """(byte offset expression parts, S7 type, symbolic name) of a reference."""
        if index is None:
            f = self.layout.field(name)
            return f.offset, None, 0, f.type, camel(name)
        array, struct = self.arrays[name]
        if struct is None:
            return array.offset, index, array.stride, array.element, None
        f = struct.field(member)
        return array.offset + f.offset, index, array.stride, f.type, f"{camel(member)}"

    def translate(self, text: str) -> str:
        out = []
        for line in text.splitlines():
            m = _CALL.match(line)
            if m:
                line = self.call(m.group(1), self.expr(m.group(2)))
            elif m := _ASSIGN.match(line):
                line = m.group(1) + self.write(_REF.fullmatch(m.group(2)), self.expr(m.group(3)))
            else:
                line = self.expr(line)
            out.append(self.locals(line))
        return "\n".join(out) + "\n"

    def expr(self, text: str) -> str:
        return _REF.sub(lambda m: self.read(m), text)

    def locals(self, text: str) -> str:
        return text


class _SCL(_Lang):
    def sym(self, m: re.Match) -> str:
        name, index, member = m.group(1), m.group(2), m.group(3)
        if index is None:
            return f'"{DB}".{camel(name)}'
        arr = {"ring": "Ring", "log": "FireLog", "valves": "Valves"}[name]
        return f'"{DB}".{arr}[{index}]' + (f".{camel(member)}" if member else "")

    def read(self, m: re.Match) -> str:
        return self.sym(m)

    def write(self, m: re.Match, value: str) -> str:
        return f"{self.sym(m)} := {value};"

    def call(self, indent: str, args: str) -> str:
        return f'{indent}"{LOG}"({args});'


class _ST(_Lang):
    def locals(self, text: str) -> str:
        return re.sub(r"(?<![0-9])#(?=[A-Za-z_])", "", text)

    def word(self, m: re.Match) -> tuple[str, str]:
        base, index, stride, type_name, _ = self.resolve(m.group(1), m.group(2), m.group(3))
        if index is None:
            return str(base // 2), type_name
        return f"{base // 2} + {index} * {stride // 2}", type_name

    def read(self, m: re.Match) -> str:
        w, t = self.word(m)
        if s7_size(t) == 2:
            return f"Regs[{w}]" if t == "WORD" else f"WORD_TO_{t}(Regs[{w}])"
        get = f"FS_Get32(W := {w}, Regs := Regs)"
        return get if t == "DWORD" else f"DWORD_TO_{t}({get})"

    def write(self, m: re.Match, value: str) -> str:
        w, t = self.word(m)
        if s7_size(t) == 2:
            return f"Regs[{w}] := {value};" if t == "WORD" else f"Regs[{w}] := {t}_TO_WORD({value});"
        v = value if t == "DWORD" else f"{t}_TO_DWORD({value})"
        return f"FS_Put32(W := {w}, V := {v}, Regs := Regs);"

    def call(self, indent: str, args: str) -> str:
        return f"{indent}{LOG}({args}, Regs := Regs);"


def _decl(rows, indent: str = "    ") -> str:
    lines = []
    for name, type_name, *rest in rows:
        doc = rest[0] if rest else ""
        init = f" := {rest[1]}" if len(rest) > 1 and rest[1] is not None else ""
        lines.append(f"{indent}{name} : {type_name}{init};" + (f" // {doc}" if doc else ""))
    return "\n".join(lines)


def _struct_rows(s: Struct) -> list[tuple]:
    return [(camel(f.name), f.type, f.doc) for f in s.fields]


def _indent(text: str, n: int) -> str:
    pad = " " * n
    return "".join(pad + line + "\n" if line else "\n" for line in text.splitlines())


def _header_comment(layout: Layout, lang: str, prefix: str) -> str:
    lines = [
        f"flexsort PLC interface, generated by plc_logic.generate: do not edit. Layout version {VERSION},",
        f"hash 16#{layout.layout_hash:08X}, {layout.size} bytes, big-endian; `flexsort plc layout --json`",
        "lists every field. The host writes only the plan ring, write_index and host_heartbeat.",
        "Encoder, clock and index arithmetic relies on two's-complement wrap-around (DINT/UDINT).",
    ]
    if lang == "scl":
        lines += [
            f'Import as an external source (TIA Portal); give "{DB}" the DB number of the s7:// URL',
            "(plc.db_number) and keep it standard access (not optimized). Call \"FS_Sorter\" once per",
            "cycle (OB1 or a cyclic OB at plc.scan_s) with Encoder from the high-speed counter and NowUs",
            "from a microsecond clock; wire Valves[k] (bit j = port j of lane k) to the outputs.",
        ]
    else:
        lines += [
            "Regs is the Modbus holding-register image (register base + k = Regs[k], high byte first),",
            "e.g. the register array of the Modbus TCP/RTU server of the runtime. Call FS_Sorter once",
            "per cycle with Encoder from the high-speed counter and NowUs from a microsecond clock;",
            "wire Valves[k] (bit j = port j of lane k) to the outputs.",
        ]
    return "".join(f"{prefix}{line}\n" for line in lines)


def scl(layout: Layout, params: FBParams) -> str:
    """The TIA Portal external source: UDTs, the standard-access global DB, the log FC, the FB."""
    consts = constants(layout)
    lang = _SCL(layout)
    out = [_header_comment(layout, "scl", "// ")]
    for s in (PLAN_ENTRY, FIRE_RECORD, SLOT):
        out.append(f'TYPE "{UDT[s.name]}"\nVERSION : 0.1\n   STRUCT\n'
                   f'{_decl(_struct_rows(s), "      ")}\n   END_STRUCT;\n\nEND_TYPE\n\n')
    ident = layout.identity()
    rows = []
    for f in layout.header:
        v = ident.get(f.name)
        init = None if v is None else (f"16#{v:08X}" if f.type == "DWORD" else str(v))
        rows.append((camel(f.name), f.type, f"{f.owner}: {f.doc}", init))
    rows += [("Valves", f"Array[0..{layout.lanes - 1}] of DWORD", "plc: valve outputs per lane"),
             ("Ring", f'Array[0..{layout.ring_capacity - 1}] of "{UDT[PLAN_ENTRY.name]}"', "host: plan ring"),
             ("FireLog", f'Array[0..{layout.fire_log_capacity - 1}] of "{UDT[FIRE_RECORD.name]}"', "plc: fire log")]
    out.append(f'DATA_BLOCK "{DB}"\n{{ S7_Optimized_Access := \'FALSE\' }}\nVERSION : 0.1\nNON_RETAIN\n'
               f'   STRUCT\n{_decl(rows, "      ")}\n   END_STRUCT;\n\nBEGIN\n\nEND_DATA_BLOCK\n\n')
    body = Template(T.LOG_BODY).substitute(consts)
    out.append(f'FUNCTION "{LOG}" : Void\n{{ S7_Optimized_Access := \'TRUE\' }}\nVERSION : 0.1\n'
               f'   VAR_INPUT\n{_decl(T.LOG_INPUTS, "      ")}\n   END_VAR\n'
               f'   VAR_TEMP\n      k : DINT;\n   END_VAR\n\nBEGIN\n{_indent(lang.translate(body), 4)}'
               f'END_FUNCTION\n\n')
    out.append(_fb(layout, params, consts, lang, scl=True))
    return "".join(out)


def _fb(layout: Layout, params: FBParams, consts: dict[str, str], lang: _Lang, scl: bool) -> str:
    ind = "      " if scl else "    "
    inputs = [(n, t, doc, None if attr is None else getattr(params, attr)) for n, t, doc, attr in T.FB_INPUTS]
    arr = "Array[0..{}] of {}" if scl else "ARRAY[0..{}] OF {}"
    slot = f'"{UDT[SLOT.name]}"' if scl else UDT[SLOT.name]
    statics = list(T.FB_STATICS) + [("Slot", arr.format(layout.pending_capacity - 1, slot), "pending table")]
    outputs = [("Valves", arr.format(layout.lanes - 1, "DWORD"), "valve outputs, bit j = port j of lane k"),
               ("Tripped", "BOOL", "watchdog tripped: all valves held off")]
    body = lang.translate(Template(T.FB_BODY).substitute(consts))
    head = f'FUNCTION_BLOCK "{FB}"\n{{ S7_Optimized_Access := \'TRUE\' }}\nVERSION : 0.1\n' if scl \
        else f"FUNCTION_BLOCK {FB}\n"
    sec = "   " if scl else ""
    parts = [head, f"{sec}VAR_INPUT\n{_decl(inputs, ind)}\n{sec}END_VAR\n"]
    if not scl:
        parts.append(f"VAR_IN_OUT\n{ind}Regs : ARRAY[0..{(layout.size + 1) // 2 - 1}] OF WORD; "
                     f"// the data block as registers\nEND_VAR\n")
    parts += [f"{sec}VAR_OUTPUT\n{_decl(outputs, ind)}\n{sec}END_VAR\n",
              f"{sec}VAR\n{_decl(statics, ind)}\n{sec}END_VAR\n",
              f"{sec}VAR_TEMP\n{_decl(T.FB_TEMPS, ind)}\n{sec}END_VAR\n"]
    if scl:
        parts.append(f"\nBEGIN\n{_indent(body, 4)}END_FUNCTION_BLOCK\n")
    else:
        parts.append(f"{body}END_FUNCTION_BLOCK\n")
    return "".join(parts)


def st(layout: Layout, params: FBParams) -> str:
    """IEC 61131-3 ST (CODESYS / TwinCAT class) over the holding-register image `Regs`."""
    consts = constants(layout)
    lang = _ST(layout)
    nregs = (layout.size + 1) // 2
    regs = f"VAR_IN_OUT\n    Regs : ARRAY[0..{nregs - 1}] OF WORD;\nEND_VAR\n"
    out = [_header_comment(layout, "st", "// ")]
    out.append(f"TYPE {UDT[SLOT.name]} :\nSTRUCT\n{_decl(_struct_rows(SLOT))}\nEND_STRUCT\nEND_TYPE\n\n")
    out.append("FUNCTION FS_Get32 : DWORD\nVAR_INPUT\n    W : DINT;\nEND_VAR\n" + regs +
               "FS_Get32 := SHL(WORD_TO_DWORD(Regs[W]), 16) OR WORD_TO_DWORD(Regs[W + 1]);\n"
               "END_FUNCTION\n\n")
    out.append("FUNCTION FS_Put32 : BOOL\nVAR_INPUT\n    W : DINT;\n    V : DWORD;\nEND_VAR\n" + regs +
               "Regs[W] := DWORD_TO_WORD(SHR(V, 16));\nRegs[W + 1] := DWORD_TO_WORD(V AND 16#FFFF);\n"
               "FS_Put32 := TRUE;\nEND_FUNCTION\n\n")
    body = lang.translate(Template(T.LOG_BODY).substitute(consts))
    out.append(f"FUNCTION {LOG} : BOOL\nVAR_INPUT\n{_decl(T.LOG_INPUTS)}\nEND_VAR\n{regs}"
               f"VAR\n    k : DINT;\nEND_VAR\n{body}{LOG} := TRUE;\nEND_FUNCTION\n\n")
    out.append(_fb(layout, params, consts, lang, scl=False))
    return "".join(out)


LANGS = {"scl": scl, "st": st}


def sources(layout: Layout, params: FBParams) -> dict[str, str]:
    """File name → text of every generated source."""
    return {FILES[lang]: fn(layout, params) for lang, fn in LANGS.items()}


def write(out_dir: Path, layout: Layout, params: FBParams, langs=("scl", "st")) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for lang in langs:
        path = out_dir / FILES[lang]
        path.write_text(LANGS[lang](layout, params), encoding="utf-8")
        written.append(path)
    return written


def main() -> int:
    from foundation.config import load_config

    cfg = load_config()
    for path in write(GENERATED, Layout.from_config(cfg), FBParams.from_config(cfg)):
        print(path, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
